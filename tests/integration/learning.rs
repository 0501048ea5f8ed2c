//! PPO's pieces on hand-computed values, tiny teacher and student runs that learn, the reward
//! scale from the teacher to the student, and checkpoints.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use actor::{Behavior, OnPolicy};
use burn::tensor::{Device, Tensor, TensorData};
use learner::checkpoint::{load, save};
use learner::gae::gae;
use learner::loss::{LossCoefficients, LossInputs, ppo_loss};
use learner::{Learnable, Learner, Mode, RunState};
use link::local::LocalLink;
use link::wire::{Field, RolloutLayout};
use link::{ChunkRef, LearnerLink};
use nets::model::{gaussian_entropy, gaussian_log_prob};
use nets::normalize::RunningMeanStd;
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use orchestrator::run::process::{behavior_for, initial_state};
use orchestrator::watch::console::Display;

fn t1(values: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), &Device::flex())
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

fn close(got: f64, want: f64, what: &str) {
    assert!((got - want).abs() < 1e-5, "{what}: {got} != {want}");
}

pub(crate) fn coefficients(clip_vloss: bool) -> LossCoefficients {
    LossCoefficients { clip_coef: 0.2, dual_clip: 0.0, clip_vloss, ent_coef: 0.01, vf_coef: 0.5, policy_gradient: 1.0 }
}

/// Two samples: ratio e^0.5 = 1.6487 with A = +1 (clipped to 1.2), ratio e^-0.5 = 0.6065 with
/// A = -2 (clipped to 0.8, and min(-1.2131, -1.6) = -1.6).
pub(crate) fn inputs(is_weight: Option<&[f32]>) -> LossInputs {
    LossInputs {
        logp: t1(&[-1.0, -2.0]),
        logp_behavior: t1(&[-1.5, -1.5]),
        advantages: t1(&[1.0, -2.0]),
        values: t1(&[1.0, 0.0]),
        values_old: t1(&[0.5, 0.5]),
        returns: t1(&[2.0, 0.0]),
        entropy: t1(&[3.0]),
        is_weight: is_weight.map(t1),
        distill: None,
        anchor: None,
    }
}

#[test]
fn clipped_surrogate_value_loss_and_entropy_by_hand() {
    let terms = ppo_loss(&coefficients(false), inputs(None));
    // Surrogate per sample: min(1.6487, 1.2) = 1.2 and min(-1.2131, -1.6) = -1.6; loss = -mean.
    close(scalar(terms.policy.clone()), -(1.2 - 1.6) / 2.0, "policy loss");
    // 0.5 * mean((1 - 2)^2, (0 - 0)^2) = 0.25.
    close(scalar(terms.value.clone()), 0.25, "value loss");
    close(scalar(terms.total), 0.2 - 0.01 * 3.0 + 0.5 * 0.25, "total");
    close(scalar(terms.clipfrac), 1.0, "both ratios are outside [0.8, 1.2]");
    let kl = ((0.5f64.exp() - 1.0 - 0.5) + ((-0.5f64).exp() - 1.0 + 0.5)) / 2.0;
    close(scalar(terms.approx_kl), kl, "approx kl");
}

#[test]
fn clipped_value_loss_takes_the_worse_of_both() {
    // Sample 1: v = 1 moved 0.5 from v_old = 0.5, clipped to 0.7: max((1-2)^2, (0.7-2)^2) = 1.69.
    // Sample 2: v = 0 moved -0.5, clipped to 0.3: max(0, 0.09) = 0.09.
    let terms = ppo_loss(&coefficients(true), inputs(None));
    close(scalar(terms.value), 0.5 * (1.69 + 0.09) / 2.0, "clipped value loss");
}

#[test]
fn importance_weights_scale_each_sample_of_the_surrogate() {
    let terms = ppo_loss(&coefficients(false), inputs(Some(&[2.0, 0.5])));
    close(scalar(terms.policy), -(2.0 * 1.2 + 0.5 * -1.6) / 2.0, "weighted policy loss");
}

/// The gradient of the policy loss with respect to log π_θ of one sample with advantage -1 whose
/// action had log-density `logp_behavior` under the policy that acted and has `logp` now.
fn policy_gradient(dual_clip: f64, logp: f32, logp_behavior: f32) -> f64 {
    let device = Device::flex().autodiff();
    let logp = Tensor::<1>::from_data(TensorData::new(vec![logp], [1]), &device).require_grad();
    let one = |x: f32| Tensor::<1>::from_data(TensorData::new(vec![x], [1]), &device);
    let inputs = LossInputs {
        logp: logp.clone(),
        logp_behavior: one(logp_behavior),
        advantages: one(-1.0),
        values: one(0.0),
        values_old: one(0.0),
        returns: one(0.0),
        entropy: one(0.0),
        is_weight: Some(one(1.0)),
        distill: None,
        anchor: None,
    };
    let terms = ppo_loss(&LossCoefficients { dual_clip, ..coefficients(false) }, inputs);
    let grads = terms.policy.backward();
    f64::from(logp.grad(&grads).expect("logp has a gradient").into_scalar::<f32>())
}

#[test]
fn a_teacher_action_the_student_found_unlikely_cannot_blow_up_the_update() {
    // A teacher-executed action at log π_θk = -20 whose log-density the update has raised to -5:
    // without the dual clip its term pulls with the ratio e^15 = 3.3e6 (a minibatch of such terms
    // is the KL spike of a diverging run), with it the term is the constant 3 A and pulls not at
    // all.
    let unbounded = policy_gradient(0.0, -5.0, -20.0);
    assert!((unbounded / 15f64.exp() - 1.0).abs() < 1e-3, "without the dual clip: {unbounded:e}");
    assert_eq!(policy_gradient(3.0, -5.0, -20.0), 0.0);
    // Where the ratio is below c, the dual clip changes nothing.
    let ratio = 2.5f64;
    assert!((policy_gradient(3.0, ratio.ln() as f32, 0.0) - ratio).abs() < 1e-4);
    assert_eq!(policy_gradient(3.0, ratio.ln() as f32, 0.0), policy_gradient(0.0, ratio.ln() as f32, 0.0));
}

#[test]
fn mixture_importance_weights_hold_for_densities_too_small_for_an_f64() {
    let mut config = TrainConfig::default();
    config.student.behavior_density = nets::config::BehaviorDensity::Mixture;
    let weight = |eps: f64, d: f64| 1.0 / (eps * d.exp() + 1.0 - eps);
    // (ε, log π_θk, log π_ξ, π_θk / (ε π_ξ + (1 - ε) π_θk) clipped at `is_weight_max` = 5).
    let cases = [
        (0.3, -2.0, -2.0, 1.0),
        (0.3, -800.0, -800.0, 1.0),
        (0.3, -800.0, -801.0, weight(0.3, -1.0)),
        (0.5, -900.0, -1000.0, 2.0),
        (0.5, -1000.0, -900.0, 0.0),
        (1.0, -10.0, -20.0, 5.0),
    ];
    for (eps, logp_behavior, logp_teacher, want) in cases {
        let got = learner::learner::is_weight(&config, eps, logp_behavior, logp_teacher) as f64;
        assert!(
            (got - want).abs() < 1e-6,
            "ε {eps}, log π_θk {logp_behavior}, log π_ξ {logp_teacher}: {got} != {want}"
        );
    }
}

#[test]
fn gaussian_log_prob_and_entropy_match_the_closed_form() {
    let device = Device::flex();
    let mean = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 1.0, -1.0, 0.5], [1, 4]), &device);
    let action = Tensor::<2>::from_data(TensorData::new(vec![0.5f32, 1.0, 0.0, 0.0], [1, 4]), &device);
    let log_std = t1(&[0.0, -1.0, 0.5, -0.5]);
    let ln_2pi = (2.0 * std::f64::consts::PI).ln();
    let mut want = 0.0;
    for ((m, a), s) in [0.0, 1.0, -1.0, 0.5].iter().zip([0.5, 1.0, 0.0, 0.0]).zip([0.0f64, -1.0, 0.5, -0.5]) {
        let z = (a - m) / s.exp();
        want += -0.5 * z * z - s - 0.5 * ln_2pi;
    }
    close(scalar(gaussian_log_prob(mean, log_std.clone(), action)), want, "log prob");
    let host = nets::policy::log_prob(&[0.0, 1.0, -1.0, 0.5], &[0.0, -1.0, 0.5, -0.5], &[0.5, 1.0, 0.0, 0.0]);
    close(host as f64, want, "host log prob");
    close(scalar(gaussian_entropy(log_std)), -1.0 + 2.0 * (1.0 + ln_2pi), "entropy");
}

#[test]
fn gae_stops_at_episode_ends() {
    // One env, three steps, γ = 0.5, λ = 0.5. The episode ends at step 1 (done), so step 1 does
    // not see step 2, and step 2 bootstraps from next_value.
    let rewards = [1.0, 2.0, 3.0];
    let values = [0.5, 1.0, 1.5];
    let dones = [0, 1, 0];
    let (adv, ret) = gae(&rewards, &values, &dones, &[2.0], 0.5, 0.5);
    let d2 = 3.0 + 0.5 * 2.0 - 1.5; // 2.5
    let d1 = 2.0 - 1.0; // 1.0, no bootstrap across the end
    let d0 = 1.0 + 0.5 * 1.0 - 0.5; // 1.0
    let want = [d0 + 0.25 * d1, d1, d2];
    for i in 0..3 {
        close(adv[i] as f64, want[i], &format!("advantage {i}"));
        close(ret[i] as f64, want[i] + values[i] as f64, &format!("return {i}"));
    }
}

/// A small task a test can learn: no obstacles, a slow target, short episodes.
pub(crate) fn tiny_config() -> TrainConfig {
    let mut config = TrainConfig::default();
    // The tiny task's thresholds were set with the previous recipe's 5 epochs an update and the
    // paper's collision penalty alone; it keeps them, so that each test measures what it names.
    config.ppo.update_epochs = 5;
    config.sim.reward.extra_collision_penalty = 0.0;
    config.sim.obstacles.count = 0;
    config.sim.target.speed_max_m_s = 0.5;
    config.sim.episode.max_steps = 100;
    config.model.teacher.hidden = vec![64, 64];
    config.ppo.num_envs = 32;
    config.ppo.num_steps = 32;
    config.ppo.total_timesteps = 60_000;
    config.ppo.learning_rate = 1e-3;
    config.run.seed = 3;
    config
}

/// Trains a fresh `M` with the serial runner; returns the final state and each update's mean return.
fn train_serial<M: Learnable>(config: &TrainConfig, behavior: Box<dyn Behavior>) -> (RunState<M>, Vec<f64>) {
    let state = RunState::<M>::init(config, &Device::flex().autodiff()).unwrap();
    train_serial_from(config, state, behavior)
}

/// Trains `state` with the serial runner; returns the final state and each update's mean return.
fn train_serial_from<M: Learnable>(
    config: &TrainConfig,
    state: RunState<M>,
    behavior: Box<dyn Behavior>,
) -> (RunState<M>, Vec<f64>) {
    let device = Device::flex().autodiff();
    let mut returns = Vec::new();
    let (state, summary) = orchestrator::run::serial::train(config, state, behavior, &device, |log, _| {
        returns.extend(log.mean_return);
        ControlFlow::Continue(())
    })
    .unwrap();
    // Every chunk the actor sent was trained on, none late.
    let m = summary.metrics;
    assert_eq!((m.chunks_stale, m.chunks_rejected, m.chunks_missing, m.chunks_unused), (0, 0, 0, 0), "{m:?}");
    assert_eq!(m.chunks_received, config.num_updates() as u64);
    assert_eq!(m.lag_max, 0, "the serial runner trains on the newest policy's chunks only");
    (state, returns)
}

#[test]
fn tiny_teacher_run_improves_its_return() {
    let config = tiny_config();
    let (_, returns) = train_serial::<MlpActorCritic>(&config, Box::new(OnPolicy));
    let k = 8;
    let first = returns[..k].iter().sum::<f64>() / k as f64;
    let last = returns[returns.len() - k..].iter().sum::<f64>() / k as f64;
    eprintln!("teacher first {first:.2} last {last:.2}");
    assert!(last > first + 2.0, "mean return should improve clearly: first {first:.2}, last {last:.2}");
}

#[test]
fn checkpoints_round_trip_and_bad_ones_are_named() {
    let mut config = tiny_config();
    config.ppo.total_timesteps = 2048;
    let device = Device::flex().autodiff();
    let (state, _) = train_serial::<MlpActorCritic>(&config, Box::new(OnPolicy));
    let dir = std::env::temp_dir().join(format!("quadtrack-ckpt-{}", std::process::id()));
    save(&dir, &config, &state).unwrap();
    assert_eq!(learner::checkpoint::load_stage(&dir).unwrap(), nets::Stage::Teacher);
    let (loaded_config, loaded) = load::<MlpActorCritic>(&dir, &device).unwrap();
    assert_eq!(loaded_config, config);
    assert_eq!(loaded.global_step, state.global_step);
    // The reward scale the actors' returns built is saved with the run, for `--resume`.
    assert!((state.return_rms.count - state.global_step as f64).abs() < 1.0, "{:?}", state.return_rms);
    assert_eq!(loaded.return_rms, state.return_rms);
    assert_eq!(loaded.obs_rms, state.obs_rms);
    let probe = Tensor::<2>::ones([1, sim::obs::TEACHER_LEN], &device);
    let a = state.model.forward(probe.clone()).mean.into_data().try_to_vec::<f32>().unwrap();
    let b = loaded.model.forward(probe).mean.into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(a, b, "the loaded policy acts as the saved one");

    // Edited files are not the ones saved together.
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(dir.join("config.toml"), text.replace("hidden = [64, 64]", "hidden = [32, 64]")).unwrap();
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("an edited file").to_string();
    assert!(err.contains("config.toml") && err.contains("not the file its state.json was saved with"), "{err}");
    std::fs::write(dir.join("config.toml"), &text).unwrap();

    // The rest as a checkpoint without file sums (written before them, as models/ were) meets it.
    forget_sums(&dir);
    // A network of another size than the weights.
    std::fs::write(dir.join("config.toml"), text.replace("hidden = [64, 64]", "hidden = [32, 64]")).unwrap();
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("mismatched weights").to_string();
    assert!(err.contains("model.bpk") && err.contains("do not fit"), "{err}");
    // A teacher checkpoint is not a student's.
    let err = load::<CnnActorCritic>(&dir, &device).err().expect("another stage").to_string();
    assert!(err.contains("holds a teacher policy, not a student"), "{err}");
    std::fs::write(dir.join("config.toml"), text).unwrap();

    // Truncated weights.
    let weights = std::fs::read(dir.join("model.bpk")).unwrap();
    std::fs::write(dir.join("model.bpk"), &weights[..weights.len() / 2]).unwrap();
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("truncated weights").to_string();
    assert!(err.contains("model.bpk"), "{err}");
    std::fs::write(dir.join("model.bpk"), &weights).unwrap();

    // An unknown layout version.
    let json = std::fs::read_to_string(dir.join("state.json")).unwrap();
    let current = format!("\"version\": {}", learner::checkpoint::CHECKPOINT_VERSION);
    std::fs::write(dir.join("state.json"), json.replace(&current, "\"version\": 99")).unwrap();
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("future version").to_string();
    assert!(err.contains("layout version 99"), "{err}");

    // A missing file.
    std::fs::remove_file(dir.join("optimizer.bpk")).unwrap();
    std::fs::write(dir.join("state.json"), json).unwrap();
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("missing optimizer").to_string();
    assert!(err.contains("optimizer.bpk"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_training_configs_name_the_field() {
    let check = crate::assert_refused::<TrainConfig>;
    check("[ppo]\nnum_envs = 0", "ppo.num_envs");
    check("[ppo]\ngamma = 1.5", "ppo.gamma");
    check("[ppo]\nlearning_rate = -1.0", "ppo.learning_rate");
    check("[ppo]\nlearnin_rate = 1.0", "unknown field");
    check("[sim.camera]\nwidth_px = 0", "camera.width_px");
    check("[runtime]\nprogress_timeout_s = 0.0", "runtime.progress_timeout_s");
    check("[runtime]\nactor_nice = 20", "runtime.actor_nice");
    check("[runtime]\nactor_nice = -1", "runtime.actor_nice");
}

/// The tiny task with a tiny camera and CNN, for student runs.
pub(crate) fn tiny_student_config() -> TrainConfig {
    let mut config = tiny_config();
    config.sim.camera.width_px = 16;
    config.sim.camera.height_px = 12;
    config.model.student.conv = vec![[8, 4, 2], [8, 3, 1]];
    config.model.student.latent = 32;
    config.model.student.hidden = vec![32];
    config.ppo.num_envs = 16;
    config.ppo.total_timesteps = 80_000;
    config.ppo.update_epochs = 3;
    // The variant PPO of the lab (docs/student-lab.md), not the defaults (DAgger).
    config.student.algorithm = nets::config::StudentAlgorithm::VariantPpo;
    (config.student.distill_weight_start, config.student.distill_weight_end) = (0.0, 0.0);
    config.student.eps_start = 0.3;
    config.student.eps_end = 0.3;
    config
}

/// The tiny teacher of the student tests, with or without reward scaling: 120k steps (after 60k
/// the tiny teachers of some seeds still leave the distance band in a fifth of their episodes;
/// after 120k, seeds 2 to 5 evaluate between -0.65 and -0.19), trained once per test process and
/// saved for every test that needs it.
pub(crate) fn trained_teacher(scale_rewards: bool) -> &'static Path {
    static DIRS: [OnceLock<PathBuf>; 2] = [OnceLock::new(), OnceLock::new()];
    DIRS[usize::from(scale_rewards)].get_or_init(|| {
        let mut config = tiny_config();
        config.ppo.total_timesteps = 120_000;
        config.ppo.scale_rewards = scale_rewards;
        let (state, _) = train_serial::<MlpActorCritic>(&config, Box::new(OnPolicy));
        let name = format!("tiny-teacher-{}-{scale_rewards}", std::process::id());
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
        save(&dir, &config, &state).unwrap();
        dir
    })
}

#[test]
fn a_student_run_keeps_its_teachers_reward_scale() {
    let teacher = trained_teacher(true);
    let mut config = tiny_student_config();
    config.ppo.total_timesteps = 8 * config.batch_size() as u64;
    let device = Device::flex().autodiff();
    let state = initial_state::<CnnActorCritic>(&config, None, Some(teacher), &device).unwrap();
    let teacher_scale = load::<MlpActorCritic>(teacher, &Device::flex()).unwrap().1.return_rms;
    assert!(teacher_scale.count > 1000.0, "the teacher's scale was learned: {teacher_scale:?}");
    assert_eq!(state.return_rms, teacher_scale, "a fresh student starts from its teacher's reward scale");
    let mixing = behavior_for(&config, Stage::Student, Some(teacher)).unwrap();
    let (state, returns) = train_serial_from(&config, state, mixing);
    assert_eq!(state.return_rms, teacher_scale, "and keeps it");
    assert_eq!(state.updates_done, 8);
    assert!(returns.iter().all(|r| r.is_finite()), "{returns:?}");
}

/// Every float parameter of `model`, flattened in the order burn visits them (a snapshot's bytes
/// would also hold each parameter's id, which differs between two networks of equal weights).
fn parameters(model: &impl burn::module::Module) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            self.0.extend(param.val().into_data().try_to_vec::<f32>().expect("f32"));
        }
    }
    let mut collect = Collect(Vec::new());
    model.visit(&mut collect);
    collect.0
}

#[test]
fn a_networks_initial_weights_follow_from_its_seed_whatever_is_seeded_after_it() {
    // Burn draws a parameter's weights when it is first read. Weights left undrawn at
    // initialisation would come from whatever seed another network (another test, the teacher
    // beside a student) gave the global generator in the meantime.
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let first = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let mut other_config = config.clone();
    other_config.run.seed += 1;
    let other = RunState::<MlpActorCritic>::init(&other_config, &device).unwrap();
    let again = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let (first, other, again) = (parameters(&first.model), parameters(&other.model), parameters(&again.model));
    assert!(first.len() > 1000, "{} parameters", first.len());
    assert_eq!(first, again, "the same seed, the same weights");
    assert_ne!(first, other, "another seed, other weights");
}

/// The entropy of each update of a tiny student trained with the serial runner from the tiny
/// teacher, as the config's variant says, with its updates' policy alone evaluated at the end.
pub(crate) fn student_entropies(config: &TrainConfig) -> (Vec<f64>, f64) {
    let teacher = trained_teacher(true);
    let device = Device::flex().autodiff();
    let state = initial_state::<CnnActorCritic>(config, None, Some(teacher), &device).unwrap();
    let mixing = behavior_for(config, Stage::Student, Some(teacher)).unwrap();
    let mut entropies = Vec::new();
    let (state, _) = orchestrator::run::serial::train(config, state, mixing, &device, |log, _| {
        assert!(log.discarded.is_none(), "update {} was discarded", log.update);
        entropies.push(log.entropy);
        ControlFlow::Continue(())
    })
    .unwrap();
    let alone =
        actor::eval::evaluate_trained(config, &state.model, &state.obs_rms, 32, true, actor::eval::EVAL_SEED).unwrap();
    (entropies, alone.mean_return)
}

#[test]
fn the_papers_variant_grows_more_random_on_a_small_task_and_the_labs_best_variant_does_not() {
    // The full task's divergence began as a student that grew more random (entropy 1.69 -> 2.0
    // before the NaN) and flew away on its own. The same happens on the tiny task (80k steps,
    // 30 s) to Algorithm 1 as written (advantages from the teacher's V_ξ, the weight π_θk/π_ξ of Eq. 6, ε constant):
    // Why is not established (one hypothesis: V_ξ values a state as if the teacher flew on from
    // it, so the student's own actions look worse than they are; another: the weight π_θk/π_ξ,
    // whose expectation is infinite once the student's σ² passes twice the teacher's). The lab's
    // best variant (the student's own values, the true mixture density, ε falling to 0, the
    // student's defaults before DAgger) does not.
    use nets::config::{AdvantageValues, BehaviorDensity};
    let mut paper = tiny_student_config();
    // On student seed 2 the entropy rises for Algorithm 1 (1.67 -> 1.87) and its student flies
    // away on its own (-11.2), while the lab's best variant's falls (1.67 -> 1.56) and it tracks (-2.6).
    paper.run.seed = 2;
    paper.student.advantage_values = AdvantageValues::Teacher;
    paper.student.behavior_density = BehaviorDensity::Teacher;
    let mut defaults = paper.clone();
    defaults.student = nets::config::StudentConfig {
        algorithm: nets::config::StudentAlgorithm::VariantPpo,
        distill_weight_start: 0.0,
        distill_weight_end: 0.0,
        ..nets::config::StudentConfig::default()
    };
    let (paper, paper_alone) = student_entropies(&paper);
    let (defaults, defaults_alone) = student_entropies(&defaults);
    let tail = |e: &[f64]| e[e.len() - 10..].iter().sum::<f64>() / 10.0;
    eprintln!(
        "entropy: paper {:.3} -> {:.3} (alone {paper_alone:.2}), the lab's best {:.3} -> {:.3} (alone {defaults_alone:.2})",
        paper[0],
        tail(&paper),
        defaults[0],
        tail(&defaults)
    );
    assert!(tail(&paper) > paper[0] + 0.15, "the paper's variant: entropy {:.3} -> {:.3}", paper[0], tail(&paper));
    assert!(tail(&defaults) < defaults[0], "the lab's best: entropy {:.3} -> {:.3}", defaults[0], tail(&defaults));
    // And on its own the paper's student flies away, the lab's best variant's tracks.
    assert!(
        paper_alone < defaults_alone - 3.0,
        "alone: the paper's variant {paper_alone:.2}, the lab's best {defaults_alone:.2}"
    );
}

/// Over one chunk of `steps` steps that the student's actor collects acting with the teacher
/// alone (ε = 1), its rewards scaled by `scale`: the mean λ = 1 return of the first quarter of
/// the steps (so the bootstrap at the end weighs little) over the mean of the teacher's V_ξ there.
fn return_over_value(teacher: &Path, scale: RunningMeanStd) -> (f64, Vec<f32>, Vec<f32>) {
    let mut config = tiny_student_config();
    (config.student.eps_start, config.student.eps_end) = (1.0, 1.0);
    // The chunk's values are V_ξ's, as Algorithm 1 takes them.
    config.student.advantage_values = nets::config::AdvantageValues::Teacher;
    let steps = 400;
    config.ppo.num_steps = steps;
    let device = Device::flex().autodiff();
    let mut state = initial_state::<CnnActorCritic>(&config, None, Some(teacher), &device).unwrap();
    state.return_rms = scale;
    let link = LocalLink::new();
    let (mut actor_link, mut learner_link) = (link.actor(), link.learner());
    // The learner publishes the state's policy and statistics; the actor takes them up.
    let _learner = Learner::new(&config, state, &device, Mode::CollectOnly, 0, &mut learner_link).unwrap();
    let n = config.ppo.num_envs;
    let mixing = behavior_for(&config, Stage::Student, Some(teacher)).unwrap();
    let mut actor = actor::Actor::<CnnActorCritic>::new(&config, 0, n, mixing).unwrap();
    assert!(actor.take_up_weights(&mut actor_link).unwrap());
    assert!(actor.collect_chunk(&mut actor_link).unwrap());
    let chunk = learner_link.receive_chunk().unwrap().expect("the chunk was sent");
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let layout = RolloutLayout::new(Stage::Student, steps, n, pixels);
    let field = |f| layout.field(chunk.payload(), f);
    let dones: Vec<u8> = field(Field::Dones).iter().map(|&d| u8::from(d != 0.0)).collect();
    let values = field(Field::Values);
    let (_, returns) =
        gae(field(Field::Rewards), values, &dones, field(Field::NextValues), config.ppo.gamma as f32, 1.0);
    let quarter = steps / 4 * n;
    let mean = |x: &[f32]| x[..quarter].iter().map(|&v| f64::from(v)).sum::<f64>() / quarter as f64;
    (mean(&returns) / mean(values), field(Field::Rewards).to_vec(), field(Field::Dones).to_vec())
}

#[test]
fn the_students_rewards_are_on_the_scale_of_the_teachers_values() {
    // The variant PPO adds V_ξ to the student's rewards: on the teacher's own reward scale, the
    // returns the teacher's actions earn are what V_ξ predicts.
    let teacher = trained_teacher(true);
    let teacher_scale = load::<MlpActorCritic>(teacher, &Device::flex()).unwrap().1.return_rms;
    let std = teacher_scale.return_std();
    let (matched, rewards, dones) = return_over_value(teacher, teacher_scale);
    let (fresh, unscaled, _) = return_over_value(teacher, RunningMeanStd::new(1));
    eprintln!("teacher's return std {std:.3}; return / V_xi: teacher's scale {matched:.3}, fresh scale {fresh:.3}");
    // The tiny teacher's critic is fitted only roughly (within a factor of about 1.5), but on its
    // own scale the returns are much nearer its V_ξ than on a fresh scale, which misses by the
    // teacher's return std (about 2.2 here) wherever no bootstrap value is added.
    assert!((0.5..2.0).contains(&matched), "on the teacher's scale, return / V_xi = {matched:.3}");
    assert!(
        matched.ln().abs() < 0.6 * fresh.ln().abs(),
        "return / V_xi: {matched:.3} on the teacher's scale is not much nearer 1 than {fresh:.3} on a fresh one"
    );
    // The same episodes (same seeds, the teacher acting): each reward is the unscaled one over
    // the teacher's std (where no episode ended: there the bootstrap V_ξ is added).
    let mut compared = 0;
    for ((&scaled, &raw), &done) in rewards.iter().zip(&unscaled).zip(&dones) {
        if done == 0.0 {
            assert!((scaled * std - raw).abs() <= 1e-3 * raw.abs().max(1e-2), "{scaled} * {std} != {raw}");
            compared += 1;
        }
    }
    assert!(compared > rewards.len() / 2, "{compared} of {}", rewards.len());
}

#[test]
fn a_student_needs_its_teachers_reward_scale() {
    let config = tiny_student_config();
    let device = Device::flex().autodiff();
    let err = initial_state::<CnnActorCritic>(&config, None, None, &device).err().expect("no teacher").to_string();
    assert!(err.contains("needs --teacher DIR"), "{err}");
    let mut unscaled = config.clone();
    unscaled.ppo.scale_rewards = false;
    let err = initial_state::<CnnActorCritic>(&unscaled, None, Some(trained_teacher(true)), &device)
        .err()
        .expect("another reward scaling than the teacher's")
        .to_string();
    assert!(err.contains("ppo.scale_rewards is false"), "{err}");
}

#[test]
fn variant_ppo_without_a_teacher_is_refused() {
    let config = tiny_student_config();
    let err = orchestrator::run::process::behavior_for(&config, nets::Stage::Student, None).err().expect("no teacher");
    assert!(err.to_string().contains("needs --teacher"), "{err}");
}

#[test]
fn safetensors_export_holds_every_parameter_in_pytorch_layout() {
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let bytes = learner::export::to_safetensors(&state.model, &state.obs_rms, vec![], Default::default()).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let shape = |name: &str| file.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}")).shape().to_vec();
    // Hidden 64 x 64 on the 50-float state: nn.Linear weights are [out, in].
    assert_eq!(shape("trunk.0.weight"), vec![64, sim::obs::TEACHER_LEN]);
    assert_eq!(shape("trunk.1.weight"), vec![64, 64]);
    assert_eq!(shape("policy_head.weight"), vec![4, 64]);
    assert_eq!(shape("value_head.bias"), vec![1]);
    assert_eq!(shape("log_std"), vec![4]);
    assert_eq!(shape("obs_mean"), vec![sim::obs::TEACHER_LEN]);
    let bias = file.tensor("policy_head.bias").unwrap();
    let first = f32::from_le_bytes(bias.data()[..4].try_into().unwrap());
    assert!((first - (-0.699)).abs() < 0.01, "the thrust bias starts at hover: {first}");
}

#[test]
fn evaluation_counts_whole_episodes_and_how_they_ended() {
    let device = Device::flex().autodiff();
    let config = tiny_student_config();
    let teacher = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let student = RunState::<CnnActorCritic>::init(&config, &device).unwrap();
    let reports = [
        actor::eval::evaluate(&config.sim, &teacher.model, None, 10, 4, true, 5).unwrap(),
        actor::eval::evaluate(&config.sim, &student.model, None, 10, 4, false, 5).unwrap(),
    ];
    for report in reports {
        assert_eq!(report.episodes, 10);
        assert!(report.mean_length > 0.0 && report.mean_length <= 100.0, "{report:?}");
        // Every episode ends by the time limit, a collision or leaving the band (or both of the last two).
        let ends = report.truncated_fraction + report.collision_fraction + report.distance_fraction;
        assert!(ends >= 1.0 - 1e-9, "{report:?}");
        assert!(report.mean_return <= 0.0, "every reward term is a penalty: {report:?}");
    }
}

/// Multiplies every float parameter of a module by NaN: a diverged update, as a mapper.
struct Poison;

impl burn::module::ModuleMapper for Poison {
    fn map_float<const D: usize>(&mut self, param: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
        param.map(|t| t.mul_scalar(f32::NAN))
    }
}

#[test]
fn non_finite_policies_are_never_published_taken_up_saved_or_loaded() {
    use burn::module::Module;
    use nets::snapshot::{PolicySnapshot, SnapshotError, apply, snapshot};
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let mut state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let dir = std::env::temp_dir().join(format!("quadtrack-nan-{}", std::process::id()));
    save(&dir, &config, &state).unwrap();
    let features = nets::Stage::Teacher.normalised_features();
    fn non_finite<T>(result: Result<T, SnapshotError>) -> bool {
        matches!(result, Err(SnapshotError::NonFinite))
    }

    // Published: a snapshot is refused for NaN weights or NaN statistics.
    let poisoned = state.model.clone().map(&mut Poison);
    assert!(non_finite(snapshot(&poisoned.valid(), &state.obs_rms, &state.return_rms)));
    let mut bad_rms = state.obs_rms.clone();
    bad_rms.var[3] = f64::INFINITY;
    assert!(non_finite(snapshot(&state.model.valid(), &bad_rms, &state.return_rms)));
    let bad_scale = RunningMeanStd { mean: vec![f64::NAN], ..state.return_rms.clone() };
    assert!(non_finite(snapshot(&state.model.valid(), &state.obs_rms, &bad_scale)));

    // Taken up: a snapshot holding NaN weights (as bytes from another process) is refused.
    let good = snapshot(&state.model.valid(), &state.obs_rms, &state.return_rms).unwrap();
    let bytes = poisoned.valid().into_record().into_bytes().unwrap().to_vec();
    let nan_weights = PolicySnapshot { model: bytes, ..good.clone() };
    assert!(non_finite(apply(state.model.valid(), &nan_weights, features)));
    let nan_stats = PolicySnapshot { obs_mean: vec![f64::NAN; features], ..good.clone() };
    assert!(non_finite(apply(state.model.valid(), &nan_stats, features)));
    let nan_scale = PolicySnapshot { return_rms: bad_scale, ..good.clone() };
    assert!(non_finite(apply(state.model.valid(), &nan_scale, features)));
    assert!(apply(state.model.valid(), &good, features).is_ok());

    // Saved: refused, and the good checkpoint stays.
    let good_model = state.model.clone();
    state.model = poisoned.clone();
    let err = save(&dir, &config, &state).expect_err("NaN weights are not saved").to_string();
    assert!(err.contains("NaN or an infinity") && err.contains("nothing was written"), "{err}");
    assert!(load::<MlpActorCritic>(&dir, &device).is_ok(), "the good checkpoint is still there");

    // Loaded (for eval, export or resume): a checkpoint whose weights are NaN is refused (one
    // without file sums, so that the weights themselves are what is checked).
    poisoned.valid().into_record().save(dir.join("model.bpk")).unwrap();
    forget_sums(&dir);
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("NaN weights are not loaded").to_string();
    assert!(err.contains("holds a NaN or an infinity"), "{err}");
    state.model = good_model;
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Trains a fresh teacher on `config` with the serial runner and the per-update progress of
/// `quadtrack train` (curve, TensorBoard events, checkpoints) into a fresh directory named `name`.
pub(crate) fn train_teacher_with_progress(config: &TrainConfig, name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(config, &device).unwrap();
    orchestrator::run::bookkeeping::train_with_progress::<MlpActorCritic, _>(
        config,
        state,
        &dir,
        "teacher",
        "test",
        Display::Lines(1),
        |s, f| Ok(orchestrator::run::serial::train(config, s, Box::new(OnPolicy), &device, f)?),
    )
    .unwrap();
    dir
}

#[test]
fn the_evaluation_during_training_is_quadtrack_eval_of_the_same_weights() {
    let mut config = tiny_config();
    config.ppo.total_timesteps = 4 * config.batch_size() as u64;
    (config.run.eval_every, config.run.eval_episodes) = (2, 8);
    let dir = train_teacher_with_progress(&config, "eval-during-training");
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let mut lines = curve.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|&h| h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let evaluated: Vec<&str> = rows.iter().map(|r| r[column("eval_return")]).collect();
    assert_eq!(evaluated.iter().filter(|e| !e.is_empty()).count(), 2, "updates 2 and 4: {evaluated:?}");
    // The last evaluation is of the saved weights: `quadtrack eval` finds the same.
    let last: f64 = evaluated[3].parse().unwrap();
    let length: f64 = rows[3][column("eval_length")].parse().unwrap();
    let eval =
        orchestrator::report::eval::evaluate::<MlpActorCritic>(&dir, 8, true, actor::eval::EVAL_SEED, None).unwrap();
    assert_eq!((last, length), (eval.mean_return, eval.mean_length));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_shipped_student_loads_and_flies_on_its_own() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/student");
    let report =
        orchestrator::report::eval::evaluate::<CnnActorCritic>(&dir, 4, true, actor::eval::EVAL_SEED, None).unwrap();
    assert_eq!(report.episodes, 4);
    // It evaluates at -0.80 over 256 episodes, 492 steps long; an untrained student leaves the
    // distance band within about 50 steps.
    assert!(report.mean_length > 150.0, "{report:?}");
}

#[test]
fn the_shipped_teacher_loads_and_tracks() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/teacher");
    let report =
        orchestrator::report::eval::evaluate::<MlpActorCritic>(&dir, 8, true, actor::eval::EVAL_SEED, None).unwrap();
    assert_eq!(report.episodes, 8);
    // Eight episodes of a policy that evaluates at -0.92 over 256: a broken load would lose the
    // target within a few dozen steps (about -10).
    assert!(report.mean_return > -5.0 && report.mean_length > 300.0, "{report:?}");
}

#[test]
fn the_shipped_exports_are_their_checkpoints_with_a_probe_of_their_own_rollout() {
    use orchestrator::report::export::{ExportArgs, run};
    for stage in [
        "teacher",
        "student",
        "teacher-fig9",
        "student-fig9",
        "teacher-robust",
        "student-robust",
        "teacher-robust-g099",
        "student-robust-g099",
    ] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models").join(stage);
        let out =
            Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("export-{stage}-{}.safetensors", std::process::id()));
        run(ExportArgs { checkpoint: dir.clone(), out: Some(out.clone()) }).unwrap();
        let (fresh, shipped) = (std::fs::read(&out).unwrap(), std::fs::read(dir.join("policy.safetensors")).unwrap());
        std::fs::remove_file(&out).unwrap();
        let (fresh, shipped) = (
            safetensors::SafeTensors::deserialize(&fresh).unwrap(),
            safetensors::SafeTensors::deserialize(&shipped).unwrap(),
        );
        let mut names = fresh.names();
        names.sort();
        let mut shipped_names = shipped.names();
        shipped_names.sort();
        // The Python package checks its policy and environment against the probe (python/tests).
        assert_eq!(names, shipped_names, "{stage}: the shipped export is `quadtrack export`'s");
        assert!(names.contains(&"probe.action_mean"), "{names:?}");
        for name in names {
            let (a, b) = (fresh.tensor(name).unwrap(), shipped.tensor(name).unwrap());
            assert!(a.shape() == b.shape() && a.data() == b.data(), "{stage}: {name} differs from a fresh export");
        }
    }
}

/// Removes the file sums from a checkpoint's `state.json`, as checkpoints written before them.
pub(crate) fn forget_sums(dir: &Path) {
    let path = dir.join("state.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("sums").expect("the checkpoint had sums");
    std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
}

#[test]
fn an_interrupted_save_leaves_the_previous_checkpoint_loadable() {
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("interrupted-save-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    state.updates_done = 1;
    save(&dir, &config, &state).unwrap();
    state.updates_done = 2;
    save(&dir, &config, &state).unwrap();
    assert_eq!(load::<MlpActorCritic>(&dir, &device).unwrap().1.updates_done, 2);
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.ends_with(".prev") && !n.ends_with(".partial")), "{names:?}");

    // A save of other weights cut short after its first renames: links to update 2's files were
    // made, the new config and weights renamed into place, the optimiser and state.json not.
    let other = dir.with_extension("other");
    let mut newer = RunState::<MlpActorCritic>::init(&tiny_config_with_seed(9), &device).unwrap();
    newer.updates_done = 3;
    save(&other, &config, &newer).unwrap();
    for name in ["config.toml", "model.bpk", "optimizer.bpk", "state.json"] {
        std::fs::hard_link(dir.join(name), dir.join(format!("{name}.prev"))).unwrap();
    }
    for name in ["config.toml", "model.bpk"] {
        // As a save does it: a new file renamed over the name, the linked one left as it was.
        std::fs::copy(other.join(name), dir.join("incoming")).unwrap();
        std::fs::rename(dir.join("incoming"), dir.join(name)).unwrap();
    }
    let (_, loaded) = load::<MlpActorCritic>(&dir, &device).unwrap();
    assert_eq!(loaded.updates_done, 2, "the checkpoint before the interrupted save");
    assert_eq!(fingerprint(&loaded), fingerprint(&state), "with its own weights");

    // Without the previous checkpoint the mismatch is an error naming the file.
    for name in ["config.toml", "model.bpk", "optimizer.bpk", "state.json"] {
        std::fs::remove_file(dir.join(format!("{name}.prev"))).unwrap();
    }
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("mixed files").to_string();
    assert!(err.contains("model.bpk") && err.contains("interrupted save"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&other).unwrap();
}

fn tiny_config_with_seed(seed: u64) -> TrainConfig {
    let mut config = tiny_config();
    config.run.seed = seed;
    config
}

/// A teacher batch of `n` samples, every number 0.1 except `returns[0]`.
pub(crate) fn flat_batch(n: usize, first_return: f32) -> learner::update::Batch {
    let mut returns = vec![0.1; n];
    returns[0] = first_return;
    learner::update::Batch {
        state: vec![0.1; n * sim::obs::TEACHER_LEN],
        actions: vec![0.1; n * sim::ACTION_LEN],
        logp_behavior: vec![-3.0; n],
        values_old: vec![0.1; n],
        advantages: (0..n).map(|i| i as f32 / n as f32 - 0.5).collect(),
        returns,
        ..Default::default()
    }
}

/// The mean actions of `state`'s policy on a fixed observation: a fingerprint of its parameters.
pub(crate) fn fingerprint(state: &RunState<MlpActorCritic>) -> Vec<f32> {
    use burn::module::Module;
    use nets::policy::{ActorCritic, ObsRows};
    let obs = vec![0.3; 2 * sim::obs::TEACHER_LEN];
    state.model.valid().decide(ObsRows { state: &obs, depth: &[], proprio: &[] }, 2, &Device::flex()).means
}

#[test]
fn an_update_with_a_non_finite_gradient_is_discarded_whole() {
    use learner::update::{NonFinite, ppo_update};
    use rand::SeedableRng;
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let before = fingerprint(&state);
    // A copy of the fresh state (burn's generator is global, so a second `init` while other
    // tests draw from it need not give the same weights).
    let fresh = RunState::<MlpActorCritic> {
        model: state.model.clone(),
        optimizer: learner::update::adam(&config),
        obs_rms: state.obs_rms.clone(),
        return_rms: state.return_rms.clone(),
        global_step: 0,
        updates_done: 0,
    };

    // An infinite return makes the value loss, and every gradient, non-finite.
    let (state, outcome) = ppo_update(&config, state, &flat_batch(64, f32::INFINITY), None, 1e-3, &mut rng, &device);
    assert!(matches!(outcome, Err(NonFinite::Gradient | NonFinite::Loss)), "{:?}", outcome.err());
    assert_eq!(fingerprint(&state), before, "the parameters are as they were");
    assert!(nets::snapshot::is_finite(&state.model, &state.obs_rms, &state.return_rms));

    // The same state then trains on a finite batch, and the optimiser took up nothing of the
    // discarded update: the result equals one from a state that never saw it.
    let (state, outcome) = ppo_update(&config, state, &flat_batch(64, 0.1), None, 1e-3, &mut rng, &device);
    assert!(outcome.is_ok());
    let after = fingerprint(&state);
    assert_ne!(after, before, "a finite update moves the parameters");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    // The discarded update shuffled once per epoch before it stopped at its first minibatch.
    use rand::seq::SliceRandom;
    let mut indices: Vec<usize> = (0..64).collect();
    indices.shuffle(&mut rng);
    let (fresh, _) = ppo_update(&config, fresh, &flat_batch(64, 0.1), None, 1e-3, &mut rng, &device);
    assert_eq!(fingerprint(&fresh), after, "Adam's moments kept nothing of the discarded update");
}

#[test]
fn a_learner_that_gets_nothing_to_train_on_stops_with_a_clear_error() {
    let mut config = tiny_config();
    config.runtime.progress_timeout_s = 0.6;
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let link = LocalLink::new();
    let (_actor_side, mut learner_side) = (link.actor(), link.learner());
    let started = std::time::Instant::now();
    let err =
        learner::learn(&config, state, &device, &mut learner_side, Mode::Train, 0, |_, _| ControlFlow::Continue(()))
            .err()
            .expect("no actor, no progress");
    let waited = started.elapsed().as_secs_f64();
    let message = err.to_string();
    assert!(message.contains("no progress") && message.contains("runtime.progress_timeout_s"), "{message}");
    assert!((0.6..5.0).contains(&waited), "stopped after {waited:.1} s");
}

#[test]
fn checkpoints_are_saved_during_training_by_the_clock() {
    let mut config = tiny_config();
    config.ppo.total_timesteps = 3 * config.batch_size() as u64;
    (config.run.eval_every, config.run.checkpoint_every, config.run.checkpoint_interval_s) = (0, 0, 1e-6);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("checkpoint-clock-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let mut saved = Vec::new();
    orchestrator::run::bookkeeping::train_with_progress::<MlpActorCritic, _>(
        &config,
        state,
        &dir,
        "teacher",
        "test",
        Display::Lines(1),
        |s, f| {
            let mut record = |log: &learner::UpdateLog, s: &RunState<MlpActorCritic>| {
                let flow = f(log, s);
                // What is on disk right after the callback of update n: update n's checkpoint.
                saved.push(load::<MlpActorCritic>(&dir, &Device::flex()).map(|(_, st)| st.updates_done).ok());
                flow
            };
            Ok(orchestrator::run::serial::train(&config, s, Box::new(OnPolicy), &device, &mut record)?)
        },
    )
    .unwrap();
    assert_eq!(saved, vec![Some(1), Some(2), Some(3)]);
    std::fs::remove_dir_all(&dir).unwrap();
}
