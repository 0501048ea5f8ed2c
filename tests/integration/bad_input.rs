//! Random and mutated bytes fed to every decoder of what another process sends (rollout chunks,
//! weights) and every reader of a file a run keeps or takes (training configs, scenarios,
//! checkpoints, curves, summaries) and every framing of the network transport (rollout, weights,
//! fixed-size and join messages): each gives a value or an error, none panics. Over shared
//! memory, messages whose header and body are plain numbers (heartbeats, metrics) have no
//! decoder to feed: every bit pattern is a value; over the network their size is checked.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use learner::RunState;
use learner::checkpoint::{load, save};
use link::net::framing::{
    JoinRequest, ROLLOUT_HEADER_BYTES, decode_join_answer, decode_join_request, decode_message, decode_rollout,
    decode_weights_message, encode_join_request, encode_rollout, encode_weights_message,
};
use link::wire::{
    ChunksTaken, Field, Heartbeat, LAYOUT_VERSION, LearnerMetrics, PolicyId, RolloutHeader, RolloutLayout, WireError,
    check_rollout, decode_weights, encode_weights,
};
use nets::snapshot::{apply, snapshot};
use nets::{MlpActorCritic, Stage, TrainConfig};
use proptest::prelude::*;
use sim::{Scenario, TomlConfig};

fn config() -> ProptestConfig {
    ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() }
}

/// The shape the fuzzed chunks are checked against: a teacher's 16 steps.
fn expected() -> RolloutLayout {
    RolloutLayout::new(Stage::Teacher, 16, 1, 0)
}

/// Headers that pass the early checks often enough to reach the later ones.
fn header() -> impl Strategy<Value = RolloutHeader> {
    let small = |n: u32| prop_oneof![Just(n), 0..64u32, any::<u32>()];
    (
        prop_oneof![Just(LAYOUT_VERSION), any::<u32>()],
        (small(16), small(2), small(0), prop_oneof![Just(0u32), 0..4u32, any::<u32>()]),
        (any::<u64>(), any::<u64>(), any::<u64>(), any::<[f64; 4]>(), any::<u32>(), any::<u32>()),
    )
        .prop_map(
            |(layout_version, (steps, envs, pixels, stage), (v, nv, sequence, reward_term_sums, pid, generation))| {
                RolloutHeader {
                    layout_version,
                    actor_id: 0,
                    policy_version: v,
                    newest_policy_version: nv,
                    sequence,
                    steps,
                    envs,
                    pixels,
                    stage,
                    reward_term_sums,
                    pid,
                    generation,
                }
            },
        )
}

/// Any 32 bits as a float: NaNs, infinities and subnormals included.
fn floats(len: impl Into<proptest::sample::SizeRange>) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(any::<u32>().prop_map(f32::from_bits), len)
}

/// A saved tiny teacher checkpoint, written once per test process.
fn checkpoint() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let mut config = TrainConfig::default();
        config.model.teacher.hidden = vec![8, 8];
        config.ppo.num_envs = 4;
        config.ppo.num_steps = 8;
        let device = Device::flex().autodiff();
        let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzzed-checkpoint-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        save(&dir, &config, &state).unwrap();
        dir
    })
}

/// `bytes` with `edits` applied: (position as a share of the length, new byte), then cut to
/// `keep` of its length.
fn mutate(bytes: &[u8], edits: &[(f64, u8)], keep: f64) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for &(at, byte) in edits {
        if !out.is_empty() {
            let i = ((at * out.len() as f64) as usize).min(out.len() - 1);
            out[i] = byte;
        }
    }
    out.truncate((keep * out.len() as f64).ceil() as usize);
    out
}

fn edits() -> impl Strategy<Value = Vec<(f64, u8)>> {
    prop::collection::vec((0.0..1.0f64, any::<u8>()), 1..8)
}

#[test]
fn a_weights_message_that_claims_an_enormous_length_is_refused_not_allocated() {
    // The model's byte string claims 2^63 - 1 bytes (bincode's varint: 0xFD, then a u64); the
    // header's length and checksum are right, as a forged message's would be.
    let mut bytes = vec![0xFD];
    bytes.extend_from_slice(&(i64::MAX as u64).to_le_bytes());
    let (mut header, _) = encode_weights(&tiny_snapshot(), PolicyId::default(), 0);
    (header.len, header.checksum) = (bytes.len() as u64, crc32(&bytes));
    let err = decode_weights(&header, &bytes).expect_err("refused");
    assert!(matches!(err, WireError::Decode(_)), "{err}");
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn chunks_of_any_header_and_payload_are_checked_without_panicking(header in header(), payload in floats(0..2048)) {
        let _ = check_rollout(&header, &payload, &expected());
    }

    #[test]
    fn chunks_of_the_right_shape_with_any_values_are_checked_without_panicking(values in floats(expected().len())) {
        let header = RolloutHeader { layout_version: LAYOUT_VERSION, steps: 16, envs: 1, ..RolloutHeader::default() };
        match check_rollout(&header, &values, &expected()) {
            Ok(layout) => {
                // What passed is something the learner can take: finite, in range.
                let dones = layout.field(&values, Field::Dones);
                prop_assert!(dones.iter().all(|&d| d == 0.0 || d == 1.0));
                prop_assert!(layout.moments(&values).var.iter().all(|&v| v >= 0.0));
            }
            Err(WireError::NonFinite(_) | WireError::OutOfRange(_)) => {}
            Err(other) => prop_assert!(false, "a chunk of the right shape refused for {other}"),
        }
    }

    #[test]
    fn weights_of_any_bytes_are_refused_or_decoded_without_panicking(
        bytes in prop::collection::vec(any::<u8>(), 0..512),
        checksum_right in any::<bool>(),
        len_right in any::<bool>(),
    ) {
        let (mut header, _) = encode_weights(&tiny_snapshot(), PolicyId::default(), 0);
        header.len = if len_right { bytes.len() as u64 } else { header.len };
        header.checksum = if checksum_right { crc32(&bytes) } else { header.checksum };
        if let Ok(snapshot) = decode_weights(&header, &bytes) {
            let _ = apply(tiny_model(), &snapshot, Stage::Teacher.normalised_features());
        }
    }

    #[test]
    fn network_messages_of_any_bytes_are_refused_or_decoded_without_panicking(
        bytes in prop::collection::vec(any::<u8>(), 0..1024),
    ) {
        let mut payload = Vec::new();
        match decode_rollout(&bytes, &mut payload) {
            Ok(header) => {
                prop_assert_eq!(ROLLOUT_HEADER_BYTES + 4 * payload.len(), bytes.len());
                let _ = check_rollout(&header, &payload, &expected());
            }
            Err(e) => prop_assert!(matches!(e, WireError::Framing { .. }), "{}", e),
        }
        if let Ok((header, snapshot)) = decode_weights_message(&bytes) {
            let _ = decode_weights(&header, snapshot);
        }
        let _ = decode_message::<ChunksTaken>(&bytes, "chunks-taken");
        let _ = decode_message::<Heartbeat>(&bytes, "heartbeat");
        let _ = decode_message::<LearnerMetrics>(&bytes, "learner metrics");
        let _ = decode_join_request(&bytes);
        let _ = decode_join_answer(&bytes);
    }

    #[test]
    fn mutated_network_messages_are_refused_or_decoded_without_panicking(edits in edits(), keep in 0.5..1.0f64) {
        let header = RolloutHeader { layout_version: LAYOUT_VERSION, steps: 16, envs: 1, ..RolloutHeader::default() };
        let rollout = encode_rollout(&header, &vec![0.5; expected().len()]);
        let mut payload = Vec::new();
        if let Ok(header) = decode_rollout(&mutate(&rollout, &edits, keep), &mut payload) {
            let _ = check_rollout(&header, &payload, &expected());
        }
        let (weights_header, weights) = encode_weights(&tiny_snapshot(), PolicyId::default(), 0);
        if let Ok((header, bytes)) = decode_weights_message(&mutate(&encode_weights_message(&weights_header, &weights), &edits, keep)) {
            let _ = decode_weights(&header, bytes);
        }
        let request = JoinRequest { layout_version: LAYOUT_VERSION, host: "a".into(), actors: 2 };
        let _ = decode_join_request(&mutate(&encode_join_request(&request), &edits, keep));
    }

    #[test]
    fn mutated_weights_are_refused_or_applied_without_panicking(edits in edits(), keep in 0.5..1.0f64) {
        // Sent with a checksum of the mutated bytes, so decoding, then burn's record reader, see them.
        let (mut header, bytes) = encode_weights(&tiny_snapshot(), PolicyId::default(), 0);
        let bytes = mutate(&bytes, &edits, keep);
        (header.len, header.checksum) = (bytes.len() as u64, crc32(&bytes));
        if let Ok(snapshot) = decode_weights(&header, &bytes) {
            let _ = apply(tiny_model(), &snapshot, Stage::Teacher.normalised_features());
        }
    }

    #[test]
    fn training_configs_of_any_text_are_refused_or_read_without_panicking(edits in edits(), keep in 0.0..1.0f64) {
        let text = toml::to_string(&TrainConfig::default()).unwrap();
        let mutated = String::from_utf8_lossy(&mutate(text.as_bytes(), &edits, keep)).to_string();
        let _ = TrainConfig::from_toml_str(&mutated);
        let _ = Scenario::from_toml_str(&mutated);
    }

    #[test]
    fn configs_of_arbitrary_text_are_refused_or_read_without_panicking(text in ".{0,200}") {
        let _ = TrainConfig::from_toml_str(&text);
        let _ = Scenario::from_toml_str(&text);
    }

    #[test]
    fn checkpoints_with_a_mutated_file_are_refused_without_panicking(
        file in prop::sample::select(vec!["state.json", "config.toml", "model.bpk", "optimizer.bpk"]),
        edits in edits(),
        keep in 0.3..1.0f64,
        forget_sums in any::<bool>(),
    ) {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzzed-{}-{}", std::process::id(), crc32(format!("{file}{edits:?}{keep}").as_bytes())));
        copy_dir(checkpoint(), &dir);
        let path = dir.join(file);
        std::fs::write(&path, mutate(&std::fs::read(&path).unwrap(), &edits, keep)).unwrap();
        if forget_sums {
            // As a checkpoint written before the file sums: the files' contents reach their readers.
            if let Ok(text) = std::fs::read_to_string(dir.join("state.json"))
                && let Ok(mut json) = serde_json::from_str::<serde_json::Value>(&text)
                && let Some(object) = json.as_object_mut()
            {
                object.remove("sums");
                std::fs::write(dir.join("state.json"), json.to_string()).unwrap();
            }
        }
        let _ = load::<MlpActorCritic>(&dir, &Device::flex().autodiff());
        let _ = learner::checkpoint::load_stage(&dir);
        let _ = learner::checkpoint::load_global_step(&dir);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn curves_and_summaries_of_any_text_are_refused_or_read_without_panicking(text in "[0-9a-z_,.\\-\n]{0,300}") {
        let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzzed-curve-{}-{}.csv", std::process::id(), crc32(text.as_bytes())));
        std::fs::write(&path, &text).unwrap();
        let _ = orchestrator::tables::read_column(&path, "mean_return");
        std::fs::remove_file(&path).unwrap();
        let _ = serde_json::from_str::<LearnerMetrics>(&text);
    }
}

/// Every chunk that gets past the check has a layout the learner's arithmetic can take; an
/// actor switched to emit a NaN, an infinity or an out-of-range value has its chunk refused with
/// the field named.
#[test]
fn a_chunk_with_a_nan_an_infinity_or_a_bad_value_is_refused_with_the_field() {
    let layout = expected();
    let header = RolloutHeader { layout_version: LAYOUT_VERSION, steps: 16, envs: 1, ..RolloutHeader::default() };
    let good = vec![0.0f32; layout.len()];
    assert!(check_rollout(&header, &good, &layout).is_ok());
    let at = |field: Field| layout.range(field).start;
    let cases = [
        (Field::Rewards, f32::NAN, "non-finite values in Rewards"),
        (Field::TeacherObs, f32::INFINITY, "non-finite values in TeacherObs"),
        (Field::Dones, 0.5, "values out of range in Dones"),
        (Field::EpisodeLengths, -3.0, "values out of range in EpisodeLengths"),
        (Field::EpisodeReturns, f32::NEG_INFINITY, "values out of range in EpisodeReturns"),
        (Field::ObsMoments, -1.0, "values out of range in ObsMoments"),
    ];
    for (field, value, said) in cases {
        let mut bad = good.clone();
        bad[at(field)] = value;
        let err = check_rollout(&header, &bad, &layout).expect_err(said).to_string();
        assert_eq!(err, said);
    }
    // An absurd header is refused without its layout being computed.
    let huge = RolloutHeader { envs: u32::MAX, ..header };
    assert!(matches!(check_rollout(&huge, &good, &layout), Err(WireError::Length { .. })));
}

fn tiny_model() -> MlpActorCritic {
    let mut config = TrainConfig::default();
    config.model.teacher.hidden = vec![8, 8];
    <MlpActorCritic as nets::policy::ActorCritic>::init(&config, &Device::flex()).unwrap()
}

fn tiny_snapshot() -> nets::snapshot::PolicySnapshot {
    let features = Stage::Teacher.normalised_features();
    let obs = nets::normalize::RunningMeanStd::new(features);
    snapshot(&tiny_model().valid(), &obs, &nets::normalize::RunningMeanStd::new(1)).unwrap()
}

/// CRC-32 (IEEE), the test's own, so it does not trust the code under test.
fn crc32(bytes: &[u8]) -> u32 {
    crate::bitwise_crc(0xedb8_8320, bytes)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

/// `quadtrack train` with `toml` as its config (`--stage student` from the shipped teacher where
/// `student`): its status and stderr, and whether it wrote its output directory.
fn train_with_config(name: &str, toml: &str, in_process: bool, student: bool) -> (bool, String, bool) {
    let dir = std::env::temp_dir().join(format!("quadtrack-huge-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("config.toml");
    std::fs::write(&config, toml).unwrap();
    let out = dir.join("run");
    let mut command = std::process::Command::new(crate::runtime::quadtrack());
    command.args(["train", "--config"]).arg(&config).arg("--out").arg(&out);
    if in_process {
        command.arg("--in-process");
    }
    if student {
        let teacher = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/teacher");
        command.args(["--stage", "student", "--teacher"]).arg(teacher);
    }
    let result = command.output().unwrap();
    let wrote = out.exists();
    std::fs::remove_dir_all(&dir).unwrap();
    (result.status.success(), String::from_utf8_lossy(&result.stderr).trim().to_string(), wrote)
}

#[test]
fn a_run_too_large_for_the_memory_is_refused_with_the_bytes_before_it_allocates() {
    // (name, config, serial runner?, student?, what the error names)
    let cases = [
        (
            "envs",
            "[ppo]\nnum_envs = 1000000000\n",
            false,
            false,
            "`ppo.num_envs` = 1000000000 (with ppo.num_steps = 64) needs",
        ),
        (
            "steps",
            "[ppo]\nnum_steps = 1000000000\n",
            true,
            false,
            "`ppo.num_envs` = 64 (with ppo.num_steps = 1000000000) needs",
        ),
        (
            "images",
            "[sim.camera]\nwidth_px = 4096\nheight_px = 4096\n",
            false,
            true,
            "`ppo.num_envs` = 64 (with ppo.num_steps = 64, 4096 x 4096 depth images) needs",
        ),
    ];
    for (name, toml, in_process, student, needle) in cases {
        let (ok, stderr, wrote) = train_with_config(name, toml, in_process, student);
        assert!(!ok, "{name}: a run of {toml:?} was accepted");
        assert!(stderr.contains(needle) && stderr.contains("available"), "{name}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{name}: one line, not {stderr:?}");
        assert!(!wrote, "{name}: the refused run wrote its directory");
    }
}
