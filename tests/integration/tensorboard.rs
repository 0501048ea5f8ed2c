//! TensorBoard event files: what a training run writes in `DIR/tb/`, read back with a decoder of
//! the test's own (framing, both checksums, the protocol buffers), and with TensorBoard's own
//! reader where Python's `tensorboard` package is installed.

use std::path::{Path, PathBuf};
use std::process::Command;

use nets::TrainConfig;

/// CRC-32C as TFRecord masks it.
fn masked(data: &[u8]) -> u32 {
    crc32c_of(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

/// CRC-32C (Castagnoli), independent of the writer's crate.
fn crc32c_of(data: &[u8]) -> u32 {
    crate::bitwise_crc(0x82f6_3b78, data)
}

fn varint(data: &[u8], at: &mut usize) -> u64 {
    let (mut value, mut shift) = (0u64, 0);
    loop {
        let byte = data[*at];
        *at += 1;
        value |= u64::from(byte & 0x7f) << shift;
        if byte < 0x80 {
            return value;
        }
        shift += 7;
    }
}

/// A message's fields: (number, bytes of a length-delimited or fixed field, value of a varint).
fn fields(data: &[u8]) -> Vec<(u64, Vec<u8>, u64)> {
    let mut at = 0;
    let mut out = Vec::new();
    while at < data.len() {
        let key = varint(data, &mut at);
        let field = key >> 3;
        match key & 7 {
            0 => {
                let v = varint(data, &mut at);
                out.push((field, Vec::new(), v));
            }
            1 => {
                out.push((field, data[at..at + 8].to_vec(), 0));
                at += 8;
            }
            5 => {
                out.push((field, data[at..at + 4].to_vec(), 0));
                at += 4;
            }
            2 => {
                let n = varint(data, &mut at) as usize;
                out.push((field, data[at..at + n].to_vec(), 0));
                at += n;
            }
            wire => panic!("wire type {wire}"),
        }
    }
    out
}

/// The scalar events of a file: (step, [(tag, value)]) each.
type Events = Vec<(u64, Vec<(String, f32)>)>;

/// Every record of an event file, its checksums checked, and the file version of the first.
fn read_events(path: &Path) -> (String, Events) {
    let bytes = std::fs::read(path).unwrap();
    let (mut at, mut version, mut events) = (0, String::new(), Vec::new());
    while at < bytes.len() {
        let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
        assert_eq!(masked(&bytes[at..at + 8]).to_le_bytes(), bytes[at + 8..at + 12], "length checksum at {at}");
        let data = &bytes[at + 12..at + 12 + len];
        assert_eq!(masked(data).to_le_bytes(), bytes[at + 12 + len..at + 16 + len], "data checksum at {at}");
        let event = fields(data);
        if let Some((_, v, _)) = event.iter().find(|f| f.0 == 3) {
            version = String::from_utf8(v.clone()).unwrap();
        }
        let step = event.iter().find(|f| f.0 == 2).map_or(0, |f| f.2);
        let mut values = Vec::new();
        for (_, summary, _) in event.iter().filter(|f| f.0 == 5) {
            for (_, value, _) in fields(summary).into_iter().filter(|f| f.0 == 1) {
                let value = fields(&value);
                let tag = String::from_utf8(value.iter().find(|f| f.0 == 1).unwrap().1.clone()).unwrap();
                let simple = f32::from_le_bytes(value.iter().find(|f| f.0 == 2).unwrap().1.clone().try_into().unwrap());
                values.push((tag, simple));
            }
        }
        if !values.is_empty() {
            events.push((step, values));
        }
        at += 16 + len;
    }
    (version, events)
}

fn event_file(dir: &Path) -> PathBuf {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("tb")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files.pop().unwrap()
}

#[test]
fn a_run_writes_its_scalars_as_tensorboard_events() {
    let mut config = TrainConfig::default();
    config.sim.obstacles.count = 0;
    config.sim.episode.max_steps = 40;
    config.model.teacher.hidden = vec![32, 32];
    (config.ppo.num_envs, config.ppo.num_steps) = (16, 32);
    config.ppo.total_timesteps = 3 * 512;
    (config.run.log_every, config.run.eval_every, config.run.eval_episodes) = (100, 1, 4);
    let dir = crate::learning::train_teacher_with_progress(&config, "tensorboard");

    let path = event_file(&dir);
    let (version, events) = read_events(&path);
    assert_eq!(version, "brain.Event:2");
    // One event per scalar, at each update's step; the values are the curve's.
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let mut lines = curve.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|&h| h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3);
    for (tag, name) in
        [("charts/eval_return", "eval_return"), ("losses/entropy", "entropy"), ("losses/approx_kl", "approx_kl")]
    {
        let written: Vec<(u64, f32)> = events
            .iter()
            .flat_map(|(step, values)| values.iter().filter(|v| v.0 == tag).map(move |v| (*step, v.1)))
            .collect();
        let expected: Vec<(u64, f32)> = rows
            .iter()
            .map(|r| (r[column("global_step")].parse().unwrap(), r[column(name)].parse::<f64>().unwrap() as f32))
            .collect();
        assert_eq!(written, expected, "{tag}");
    }
    let tags: std::collections::BTreeSet<&str> = events.iter().flat_map(|e| e.1.iter().map(|v| v.0.as_str())).collect();
    for tag in
        ["losses/policy_loss", "losses/value_loss", "losses/clipfrac", "perf/env_steps_per_s", "charts/learning_rate"]
    {
        assert!(tags.contains(tag), "{tag} in {tags:?}");
    }

    // TensorBoard's own reader, where it is installed.
    let probe = Command::new("python3").args(["-c", "import tensorboard"]).output();
    if probe.is_ok_and(|o| o.status.success()) {
        let script = "import sys\nfrom tensorboard.backend.event_processing.event_accumulator import EventAccumulator\n\
            a = EventAccumulator(sys.argv[1]); a.Reload()\n\
            print(len(a.Scalars('losses/entropy')), a.Scalars('losses/entropy')[-1].step)";
        let out = Command::new("python3").args(["-c", script]).arg(&path).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(text.trim(), format!("3 {}", rows[2][column("global_step")]), "TensorBoard reads it");
    } else {
        eprintln!("skipped TensorBoard's own reader: python3 has no tensorboard package");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
