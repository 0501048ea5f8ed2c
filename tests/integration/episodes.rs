//! Test episodes and experiments as a user meets them: `quadtrack render` pictures of the shipped
//! policies, scenario files for `eval` and `render`, and `quadtrack experiment` over seeds.

use std::path::{Path, PathBuf};
use std::process::Command;

use nets::{MlpActorCritic, TrainConfig};
use orchestrator::report::experiment::{ExperimentArgs, RunResult};
use orchestrator::watch::console::DisplayArgs;

/// Plain lines, as without a terminal, and none per update.
const QUIET_LINES: DisplayArgs = DisplayArgs { log_every: Some(0), verbose: false };
use orchestrator::report::render::RenderArgs;

fn models(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models").join(name)
}

/// A fresh directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Pixels of `png` within `tolerance` of `colour` in the left `columns` of the picture.
fn count_colour(png: &image::RgbImage, colour: [u8; 3], columns: u32, tolerance: i32) -> usize {
    png.enumerate_pixels()
        .filter(|(x, _, p)| {
            *x < columns && p.0.iter().zip(colour).all(|(&a, b)| (a as i32 - b as i32).abs() <= tolerance)
        })
        .count()
}

/// Renders the shipped policy `name` and checks the picture: its size, and the map's pixels show
/// the obstacles (grey discs), the target's path (blue) and the tracker's (red).
fn check_render(name: &str, expected_size: (u32, u32)) {
    let dir = scratch(&format!("render-{name}"));
    let out = dir.join(format!("{name}.png"));
    let args = RenderArgs {
        checkpoint: models(name),
        seed: actor::eval::EVAL_SEED,
        scenario: None,
        stochastic: false,
        out: out.clone(),
        gif: name == "teacher",
    };
    orchestrator::report::render::run(args).unwrap();
    let png = image::open(&out).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), expected_size);
    let map = orchestrator::report::render::SIZE.1; // the map is the square at the left
    // Obstacles: grey (110, 110, 110) at 55% over white.
    let obstacle = count_colour(&png, [175, 175, 175], map, 3);
    let target = count_colour(&png, [30, 90, 220], map, 0);
    let tracker = count_colour(&png, [220, 40, 40], map, 0);
    assert!(obstacle > 2000, "obstacle pixels: {obstacle}");
    // A path of a few metres drawn 3 pixels wide.
    assert!(target > 300 && tracker > 300, "target {target}, tracker {tracker} pixels");
    if name == "teacher" {
        let gif = std::fs::read(out.with_extension("gif")).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn render_draws_the_teachers_episode() {
    check_render("teacher", orchestrator::report::render::SIZE);
}

#[test]
fn render_draws_the_students_episode_with_its_depth_images() {
    let (w, h) = orchestrator::report::render::SIZE;
    check_render("student", (w, h + orchestrator::report::render::DEPTH_ROW));
}

#[test]
fn the_shipped_scenarios_change_the_task_and_bad_ones_are_named() {
    let teacher = models("teacher");
    let scenarios = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios");
    let plain = orchestrator::report::eval::evaluate::<MlpActorCritic>(&teacher, 4, true, 7, None).unwrap();
    for name in ["dense-obstacles.toml", "fast-target.toml", "perturbed-dynamics.toml", "sparse-obstacles.toml"] {
        let path = scenarios.join(name);
        let report = orchestrator::report::eval::evaluate::<MlpActorCritic>(&teacher, 4, true, 7, Some(&path)).unwrap();
        assert_ne!(report.returns, plain.returns, "{name} changes the episodes");
    }
    // Through the command line: one line naming the field, exit code 1.
    let dir = scratch("bad-scenario");
    for (text, needle) in [
        ("[obstacles]\ncount = -3\n", "obstacles.count"),
        ("[target]\nspeed_max = 3.0\n", "target.speed_max"),
        ("[camera]\nwidth_px = 8\n", "camera.width_px"),
        ("[reward]\ncollision_penalty = 1.0\n", "reward"),
        ("[quadrotor]\nmass_kg = -1.0\n", "quadrotor.mass_kg"),
        ("[camera.noise]\nedge_dropout = 2.0\n", "camera.noise.edge_dropout"),
        ("[obstacles]\nradius_max_m = 0.1\n", "obstacles.radius_max_m"),
    ] {
        let path = dir.join("bad.toml");
        std::fs::write(&path, text).unwrap();
        let out = Command::new(crate::runtime::quadtrack())
            .args(["eval", "--episodes", "1", "--checkpoint"])
            .arg(&teacher)
            .arg("--scenario")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{text}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
        assert!(stderr.contains(needle) && stderr.contains("bad.toml"), "{text}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A tiny teacher config: no obstacles, short episodes, 2 updates of 512 steps.
fn tiny_teacher_config() -> TrainConfig {
    let mut config = TrainConfig::default();
    config.sim.obstacles.count = 0;
    config.sim.episode.max_steps = 50;
    config.model.teacher.hidden = vec![32, 32];
    (config.ppo.num_envs, config.ppo.num_steps) = (16, 32);
    (config.run.log_every, config.run.eval_every, config.run.eval_episodes) = (100, 1, 4);
    config
}

#[test]
fn an_experiment_runs_every_arm_and_seed_once_and_reports_them() {
    let dir = scratch("experiment");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, toml::to_string(&tiny_teacher_config()).unwrap()).unwrap();
    let record = dir.join("record");
    let experiment = |set: &str| {
        format!(
            r#"title = "tiny"
total_timesteps = 1024
eval_episodes = 8
evaluate_on = "{config}"
compare = [["plain", "slow"]]
thresholds = [-1000.0, 1000.0]
record = "{record}"
[[arms]]
name = "plain"
label = "lr 3e-4"
stage = "teacher"
config = "{config}"
seeds = [1, 2]
[[arms]]
name = "slow"
label = "lr 1e-5"
stage = "teacher"
config = "{config}"
set = {{ {set} }}
seeds = [1]
"#,
            config = config.display(),
            record = record.display()
        )
    };
    let file = dir.join("tiny-experiment.toml");
    let out = dir.join("out");
    let run_into = |out: &Path, arms: &[&str]| {
        orchestrator::report::experiment::run(ExperimentArgs {
            file: file.clone(),
            out: Some(out.to_path_buf()),
            report_only: false,
            arms: arms.iter().map(|a| a.to_string()).collect(),
            display: QUIET_LINES,
            serve: Default::default(),
        })
    };
    let run = || run_into(&out, &[]);

    // A misspelt key of `set` is named.
    std::fs::write(&file, experiment("ppo.learning_rat = 1e-5")).unwrap();
    let err = format!("{:#}", run().unwrap_err());
    assert!(err.contains("ppo.learning_rat") && err.contains("arms[1]"), "{err}");

    // The slow arm also sets a budget of its own.
    std::fs::write(&file, experiment("ppo.learning_rate = 1e-5, ppo.total_timesteps = 2048")).unwrap();
    run().unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let runs = |arm: usize| report["arms"][arm]["runs"].as_array().unwrap().len();
    assert_eq!((runs(0), runs(1)), (2, 1));
    let pairs = report["comparisons"][0]["pairs"].as_u64();
    assert_eq!(pairs, Some(2));
    let slow = learner::checkpoint::load_config(&out.join("slow-s1")).unwrap();
    assert_eq!((slow.ppo.learning_rate, slow.run.seed, slow.ppo.total_timesteps), (1e-5, 1, 2048));
    assert_eq!(image::open(out.join("figure.png")).unwrap().width(), 1600);
    let table = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(table.contains("| lr 3e-4 | 2 | 1.0k | s1: ") && table.contains("| lr 1e-5 | 1 | 2.0k | s1: "), "{table}");

    // The final evaluation is `quadtrack eval` of the saved weights on the experiment's task.
    let result: RunResult =
        serde_json::from_str(&std::fs::read_to_string(out.join("plain-s2/final-eval.json")).unwrap()).unwrap();
    let eval = orchestrator::report::eval::evaluate::<MlpActorCritic>(
        &out.join("plain-s2"),
        8,
        true,
        actor::eval::EVAL_SEED,
        None,
    )
    .unwrap();
    assert_eq!((result.steps, result.eval.returns), (1024, eval.returns));

    // `quadtrack runs` lists the three, finished, from their files.
    let lines = orchestrator::report::runs::list(&out);
    let names: Vec<&str> = lines.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["plain-s1", "plain-s2", "slow-s1"]);
    let steps: Vec<Option<u64>> = lines.iter().map(|l| l.steps).collect();
    assert_eq!(steps, [Some(1024), Some(1024), Some(2048)]);
    assert!(lines.iter().all(|l| l.finished() && l.stage == Some(nets::Stage::Teacher)));
    assert!(lines.iter().all(|l| l.last_eval.is_some()), "{lines:?}");

    // Each run's time to the thresholds: at once to a return of -1000, never to +1000.
    let reached = &report["arms"][0]["progress"][0]["reached"];
    assert!(reached[0]["steps"].as_f64().is_some_and(|s| s <= 1024.0) && reached[1]["steps"].is_null(), "{reached}");
    assert!(table.contains("| plain | 1 | ") && table.contains("to 1000.00"), "{table}");

    // Run again: every run is kept, none trained again.
    let curve = std::fs::read_to_string(out.join("plain-s1/curve.csv")).unwrap();
    run().unwrap();
    assert_eq!(std::fs::read_to_string(out.join("plain-s1/curve.csv")).unwrap(), curve);

    // Elsewhere (a fresh clone, say), the runs come from the record, and the report is the same.
    let elsewhere = dir.join("elsewhere");
    run_into(&elsewhere, &["slow"]).unwrap();
    assert!(!elsewhere.join("plain-s1").exists(), "--arms trains and takes only the arms named");
    run_into(&elsewhere, &[]).unwrap();
    assert_eq!(std::fs::read_to_string(elsewhere.join("plain-s1/curve.csv")).unwrap(), curve);
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(elsewhere.join("report.json")).unwrap()).unwrap();
    assert_eq!(again["arms"], report["arms"]);
    let unknown = format!("{:#}", run_into(&dir.join("unused"), &["nope"]).unwrap_err());
    assert!(unknown.contains("no arm named \"nope\""), "{unknown}");

    // A recorded run of another config than its arm's is refused, not taken or trained over.
    let mut other = learner::checkpoint::load_config(&record.join("slow-s1")).unwrap();
    other.ppo.learning_rate = 2e-5;
    let recorded = record.join("slow-s1/config.toml");
    std::fs::write(&recorded, toml::to_string(&other).unwrap()).unwrap();
    let err = format!("{:#}", run_into(&dir.join("third"), &[]).unwrap_err());
    assert!(err.contains("slow-s1") && err.contains("another config"), "{err}");
    assert_eq!(
        learner::checkpoint::load_config(&record.join("slow-s1")).unwrap(),
        other,
        "the record is left as it was"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
