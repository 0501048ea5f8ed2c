//! The learner component over the in-process link, fed chunks that no well-behaved actor would
//! send: what it accepts, rejects, drops as stale and counts as missing.

use std::ops::ControlFlow;

use burn::tensor::Device;
use learner::{Learner, Mode, RunState};
use link::ActorLink;
use link::local::{LocalChunk, LocalLink};
use link::wire::{LAYOUT_VERSION, LearnerMetrics, RolloutHeader, RolloutLayout, stage_code};
use nets::{MlpActorCritic, Stage, TrainConfig};

/// A teacher run whose batch is one chunk of 8 environments x 4 steps.
fn config() -> TrainConfig {
    let mut config = TrainConfig::default();
    config.model.teacher.hidden = vec![16];
    config.ppo.num_envs = 8;
    config.ppo.num_steps = 4;
    config.ppo.num_minibatches = 1;
    config.ppo.update_epochs = 1;
    config.ppo.total_timesteps = 1_000_000;
    config
}

/// A chunk of actor `actor`, sequence number `sequence`, collected by policy `version`, with
/// `spoil` applied to its header and payload.
fn chunk(actor: u32, sequence: u64, version: u64, spoil: fn(&mut RolloutHeader, &mut [f32])) -> LocalChunk {
    let layout = RolloutLayout::new(Stage::Teacher, 4, 8, 0);
    let mut header = RolloutHeader {
        layout_version: LAYOUT_VERSION,
        actor_id: actor,
        policy_version: version,
        newest_policy_version: version,
        sequence,
        steps: 4,
        envs: 8,
        stage: stage_code(Stage::Teacher),
        ..RolloutHeader::default()
    };
    let mut payload = vec![0.0; layout.len()];
    spoil(&mut header, &mut payload);
    LocalChunk::new(header, payload)
}

fn unspoilt(_: &mut RolloutHeader, _: &mut [f32]) {}

/// Hands the learner each chunk in turn, one step per chunk, and returns its final counters.
fn learner_counts(chunks: Vec<LocalChunk>) -> LearnerMetrics {
    let config = config();
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let link = LocalLink::new();
    let mut learner_link = link.learner();
    let mut learner = Learner::new(&config, state, &device, Mode::CollectOnly, 0, &mut learner_link).unwrap();
    for chunk in chunks {
        link.push_chunk(chunk);
        let flow = learner.step(&mut learner_link, &mut |_, _| ControlFlow::Continue(())).unwrap();
        assert!(flow.is_continue());
    }
    learner.finish(&mut learner_link).unwrap().1.metrics
}

#[test]
fn the_learner_accepts_rejects_and_counts_chunks_by_their_content() {
    let metrics = learner_counts(vec![
        // Three good chunks of actor 0: each fills a batch, so the policy reaches version 3.
        chunk(0, 0, 0, unspoilt),
        chunk(0, 1, 1, unspoilt),
        chunk(0, 2, 2, unspoilt),
        // Collected by version 0, three updates ago: beyond `runtime.max_policy_lag` (2).
        chunk(0, 3, 0, unspoilt),
        // Actor 0 skips sequence numbers 4 and 5.
        chunk(0, 6, 3, unspoilt),
        // Actor 7 sends what cannot be trained on.
        chunk(7, 0, 4, |header, _| header.layout_version = 99),
        chunk(7, 1, 4, |header, _| header.steps = 5),
        chunk(7, 2, 4, |_, payload| payload[0] = f32::NAN),
        // The observation moments come last in the payload.
        chunk(7, 3, 4, |_, payload| *payload.last_mut().unwrap() = f32::INFINITY),
    ]);
    let counts = (metrics.chunks_received, metrics.chunks_stale, metrics.chunks_rejected, metrics.chunks_missing);
    assert_eq!(counts, (4, 1, 4, 2), "received, stale, rejected, missing: {metrics:?}");
    assert_eq!(metrics.updates, 4);
    assert_eq!(metrics.global_step, 4 * 32, "only accepted chunks count as steps");
}

#[test]
fn chunks_that_arrive_together_are_all_taken_in_one_step_though_each_fills_a_batch() {
    let config = config();
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let link = LocalLink::new();
    let (mut actor_link, mut learner_link) = (link.actor(), link.learner());
    let mut learner = Learner::new(&config, state, &device, Mode::CollectOnly, 0, &mut learner_link).unwrap();
    // Two chunks of actor 0 and one of actor 1, all collected by version 0, arrive before the
    // learner looks; the batch holds one. No further chunk comes to wake it, and the actors wait
    // for these to be taken, so one step must take all three.
    for (actor, sequence) in [(0, 0), (0, 1), (1, 0)] {
        link.push_chunk(chunk(actor, sequence, 0, unspoilt));
    }
    let mut updates = 0;
    let flow = learner.step(&mut learner_link, &mut |_, _| {
        updates += 1;
        ControlFlow::Continue(())
    });
    assert!(flow.unwrap().is_continue());
    assert_eq!(updates, 3, "one update per chunk");
    let taken = actor_link.newest_chunks_taken().unwrap().expect("the learner published what it took");
    assert_eq!((taken.of(0, 0, 0), taken.of(1, 0, 0)), (Some(2), Some(1)), "chunks taken of actors 0 and 1");
    let metrics = learner.finish(&mut learner_link).unwrap().1.metrics;
    assert_eq!((metrics.chunks_received, metrics.chunks_unused, metrics.chunks_stale), (3, 0, 0));
}
