//! What a person sees: the web dashboard of a live run loaded in headless Chromium, the
//! dashboard of finished runs, and the terminal view under tmux. Chromium and tmux come from
//! the distribution's packages (`.ci/run` installs them when missing); a test without them says
//! so and checks what it can without.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;

use crate::runtime::{assert_scope_clean, quadtrack, tiny_config, unique};

/// A quadtrack process whose stderr lines are collected as they come; killed and reaped if the
/// test fails before joining it.
struct Watched {
    child: Option<Child>,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Watched {
    fn spawn(args: &[&str]) -> Watched {
        let mut child = Command::new(quadtrack())
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the quadtrack binary starts");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (stderr, sink) = (child.stderr.take().unwrap(), lines.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Watched { child: Some(child), lines }
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().unwrap().id()
    }

    fn stderr(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    /// The address of the dashboard it announced on stderr.
    fn dashboard_addr(&self, limit: Duration) -> String {
        let start = Instant::now();
        loop {
            let announced = self.lines.lock().unwrap().iter().find_map(|l| {
                l.split_once("dashboard at http://").map(|(_, rest)| rest.split(['/', ' ']).next().unwrap().to_string())
            });
            if let Some(addr) = announced {
                return addr;
            }
            assert!(start.elapsed() < limit, "no dashboard address announced; stderr:\n{}", self.stderr());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Asks it to stop (SIGINT, as Ctrl-C) and waits for it; whether it exited well.
    fn interrupt_and_join(mut self, limit: Duration) -> bool {
        let mut child = self.child.take().unwrap();
        kill(Pid::from_raw(child.id() as i32), Signal::SIGINT).unwrap();
        let start = Instant::now();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status.success();
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let _ = child.wait();
                panic!("quadtrack did not stop in {limit:?}; stderr:\n{}", self.stderr());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Watched {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The body of `GET path` from `addr`, and its status line.
fn get(addr: &str, path: &str) -> (String, String) {
    let mut stream = std::net::TcpStream::connect(addr).unwrap_or_else(|e| panic!("cannot reach {addr}: {e}"));
    // HTTP/1.0: the answer comes whole, not in chunks.
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let (head, body) = response.split_once("\r\n\r\n").expect("an HTTP response");
    (head.lines().next().unwrap_or("").to_string(), body.to_string())
}

fn snapshot(addr: &str) -> Value {
    let (status, body) = get(addr, "/api/snapshot");
    assert!(status.contains("200"), "{status}");
    serde_json::from_str(&body).unwrap()
}

/// The values of `column` in a snapshot table (`{"columns": [...], "rows": [[...]]}`).
fn column(table: &Value, column: &str) -> Vec<f64> {
    let i = table["columns"].as_array().unwrap().iter().position(|c| c == column).unwrap_or_else(|| panic!("{column}"));
    table["rows"].as_array().unwrap().iter().filter_map(|row| row[i].as_f64()).collect()
}

/// Chromium, which the build found installed (`tests/build.rs`): the distribution's names for it.
fn installed_chromium() -> PathBuf {
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .find_map(|name| {
            let found = Command::new("sh").args(["-c", &format!("command -v {name}")]).output().ok()?;
            let path = String::from_utf8(found.stdout).ok()?.trim().to_string();
            (!path.is_empty()).then(|| PathBuf::from(path))
        })
        .expect("chromium, which the build found, is on the PATH")
}

/// The page at `url` as headless Chromium has it after its script ran for a few seconds.
fn rendered_dom(chromium: &Path, url: &str) -> String {
    let out = Command::new(chromium)
        .args(["--headless=new", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000", "--dump-dom", url])
        .stderr(Stdio::null())
        .output()
        .expect("chromium starts");
    assert!(out.status.success(), "chromium failed: {:?}", out.status);
    String::from_utf8(out.stdout).unwrap()
}

/// The value of attribute `name` in every element of `dom` that has it, in order.
fn attributes<'a>(dom: &'a str, name: &str) -> Vec<&'a str> {
    let key = format!(" {name}=\"");
    dom.match_indices(&key).map(|(at, _)| dom[at + key.len()..].split('"').next().unwrap()).collect()
}

/// The part of `dom` holding the chart `id` (up to the next chart).
fn chart<'a>(dom: &'a str, id: &str) -> &'a str {
    let start = dom.find(&format!("data-chart=\"{id}\"")).unwrap_or_else(|| panic!("no chart {id} on the page"));
    let rest = &dom[start + 1..];
    &dom[start..start + 1 + rest.find("data-chart=").unwrap_or(rest.len())]
}

/// The (points, last value) of series `label` in a chart's part of the page.
fn drawn_series(chart: &str, label: &str) -> (usize, f64) {
    let key = format!("data-series=\"{label}\"");
    let at = chart.find(&key).unwrap_or_else(|| panic!("no series {label}: {chart}"));
    let element = &chart[at..at + chart[at..].find('>').unwrap()];
    let points = attributes(element, "data-points")[0].parse().unwrap();
    let last = attributes(element, "data-last")[0].parse().unwrap();
    (points, last)
}

/// A chart's y ticks are evenly spaced at a step of 1, 2 or 5 x 10^k, its x ticks too, both
/// axes are labelled, and a chart of a quantity that cannot be negative starts at 0.
fn assert_nice_axes(chart: &str, id: &str, non_negative: bool) {
    let ticks = |axis: &str| -> Vec<f64> {
        let key = format!("data-tick=\"{axis}\"");
        chart
            .match_indices(&key)
            .map(|(at, _)| {
                let element = &chart[at..at + chart[at..].find('>').unwrap()];
                attributes(element, "data-value")[0].parse().unwrap()
            })
            .collect()
    };
    for axis in ["x", "y"] {
        let values = ticks(axis);
        assert!(values.len() >= 2, "{id}: {axis} ticks {values:?}");
        let step = values[1] - values[0];
        let mantissa = step / 10f64.powf(step.log10().floor());
        assert!(
            [1.0, 2.0, 5.0, 10.0].iter().any(|m| (mantissa - m).abs() < 1e-6),
            "{id}: {axis} ticks {values:?} step by {step}"
        );
        for pair in values.windows(2) {
            assert!(((pair[1] - pair[0]) - step).abs() <= 1e-9 * step.abs().max(1.0), "{id}: {axis} ticks {values:?}");
        }
        assert_eq!(attributes(chart, "data-axis").len(), 2, "{id}: both axes labelled");
    }
    let y = ticks("y");
    if non_negative {
        assert_eq!(y[0], 0.0, "{id}: a quantity that cannot be negative starts at 0, not {y:?}");
    }
    assert!(!chart.contains(">-0<"), "{id}: a tick reads -0");
}

/// The numbers of `column` in the CSV file at `path`, as the run wrote them.
fn file_column(path: &Path, column: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let i = lines.next().unwrap().split(',').position(|c| c == column).unwrap_or_else(|| panic!("{column}"));
    lines.filter_map(|line| line.split(',').nth(i)?.parse().ok()).collect()
}

/// A series drawn on the page has points, and its last one is a figure the run wrote.
fn assert_drawn_from(file: &Path, column_name: &str, (points, last): (usize, f64), what: &str) {
    assert!(points >= 2, "{what}: {points} points drawn");
    let values = file_column(file, column_name);
    assert!(
        values.iter().any(|v| (v - last).abs() <= 1e-9 * v.abs().max(1.0)),
        "{what}: {last} is not among the {} values of {column_name} in {}",
        values.len(),
        file.display()
    );
}

#[test]
#[cfg_attr(not(has_chromium), ignore = "needs Chromium, which this machine lacks (.ci/run installs it)")]
fn a_live_runs_dashboard_page_shows_its_processes_throughput_and_learning_in_chromium() {
    let (run, dir) = unique("dashboard");
    let config = tiny_config(&dir, 1_000_000, 0);
    let out = dir.join("out");
    let train = Watched::spawn(&[
        "train",
        "--run",
        &run,
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--actors",
        "2",
        "--report-every",
        "0.5",
        "--dashboard",
        "127.0.0.1:0",
    ]);
    let addr = train.dashboard_addr(Duration::from_secs(30));
    // Live data: throughput rows, updates and all three processes.
    let start = Instant::now();
    loop {
        let s = snapshot(&addr);
        let run = &s["runs"][0];
        let rows = |t: &str| run[t]["rows"].as_array().map_or(0, Vec::len);
        let processes = run["live"]["processes"].as_array().map_or(0, Vec::len);
        if rows("throughput") >= 3 && rows("curve") >= 3 && processes == 3 {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(90), "no live data; snapshot {s}; stderr:\n{}", train.stderr());
        std::thread::sleep(Duration::from_millis(200));
    }
    let (status, page) = get(&addr, "/");
    assert!(status.contains("200") && page.contains("<script>"), "{status}");
    assert!(get(&addr, "/nothing-here").0.contains("404"));

    let chromium = installed_chromium();
    let dom = rendered_dom(&chromium, &format!("http://{addr}/"));
    // Taken after the page's own fetch, so every figure it drew is in this one.
    let after = snapshot(&addr);
    let view = &after["runs"][0];
    // The process table: the learner and both actors, the run's real children.
    let children = std::fs::read_to_string(format!("/proc/{0}/task/{0}/children", train.pid())).unwrap();
    let mut children: Vec<&str> = children.split_whitespace().collect();
    children.sort();
    let mut shown = attributes(&dom, "data-pid");
    shown.sort();
    assert_eq!(shown, children, "the page's process table against the orchestrator's children");
    assert_eq!(attributes(&dom, "data-label"), ["learner", "actor 0", "actor 1"]);
    let live: Vec<String> =
        view["live"]["processes"].as_array().unwrap().iter().map(|p| p["pid"].to_string()).collect();
    let mut live: Vec<&str> = live.iter().map(String::as_str).collect();
    live.sort();
    assert_eq!(shown, live);
    // The charts are drawn from the run's own figures.
    let throughput = &out.join("throughput.csv");
    let env = chart(&dom, "env_steps_per_s");
    assert_drawn_from(throughput, "env_steps_per_s", drawn_series(env, "all actors"), "env steps/s");
    assert_drawn_from(throughput, "actor_1_steps_per_s", drawn_series(env, "actor 1"), "actor 1 steps/s");
    let learner = drawn_series(chart(&dom, "learner_samples_per_s"), "samples/s");
    assert_drawn_from(throughput, "learner_samples_per_s", learner, "learner samples/s");
    let lag = drawn_series(chart(&dom, "lag"), "max");
    assert_drawn_from(throughput, "lag_max", lag, "policy lag");
    let curve = &out.join("curve.csv");
    let training = drawn_series(chart(&dom, "return"), "training");
    assert_drawn_from(curve, "mean_return", training, "training return");
    let entropy = drawn_series(chart(&dom, "entropy"), "entropy");
    assert_drawn_from(curve, "entropy", entropy, "entropy");
    // Every chart's axes: ticks at 1, 2 or 5 x 10^k, units on both axes, and zero at the
    // bottom of a quantity that cannot be negative.
    for id in ["env_steps_per_s", "learner_samples_per_s", "updates_per_s", "learner_wait", "lag", "chunks", "length"] {
        assert_nice_axes(chart(&dom, id), id, true);
    }
    for id in ["return", "entropy"] {
        assert_nice_axes(chart(&dom, id), id, false);
    }
    // The run card: its directory, machine and budget.
    assert_eq!(attributes(&dom, "data-run"), [out.to_str().unwrap()]);
    let machine = view["info"]["machine"].as_str().unwrap();
    assert!(dom.contains(machine), "the machine {machine} is not on the page");
    assert!(dom.contains("data-field=\"ETA\""), "no ETA on the page");
    assert!(train.interrupt_and_join(Duration::from_secs(60)), "the run did not stop cleanly");
    assert_scope_clean(&run);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two finished teacher runs of 6 updates each, trained once per test process: their parent
/// directory and the runs.
fn two_finished_runs() -> &'static (PathBuf, Vec<PathBuf>) {
    static RUNS: std::sync::OnceLock<(PathBuf, Vec<PathBuf>)> = std::sync::OnceLock::new();
    RUNS.get_or_init(|| {
        let (run, dir) = unique("dashboard-finished");
        let config = tiny_config(&dir, 6, 0);
        let outs: Vec<PathBuf> = ["a", "b"].iter().map(|name| dir.join(name)).collect();
        for (i, out) in outs.iter().enumerate() {
            let run = format!("{run}-{i}");
            let output = Command::new(quadtrack())
                .args(["train", "--run", &run, "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()])
                .args(["--report-every", "0.2"])
                .output()
                .unwrap();
            assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
            // Without a terminal the plain lines are written, and the throughput log beside the curve.
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(stderr.contains("[quadtrack] ") && stderr.contains("done in"), "{stderr}");
            assert!(out.join("throughput.csv").is_file() && out.join("run-info.json").is_file());
        }
        (dir, outs)
    })
}

/// `quadtrack dashboard` serving the two finished runs, and its address.
fn serve_finished_runs(outs: &[PathBuf]) -> (Watched, String) {
    let (a, b) = (outs[0].to_str().unwrap(), outs[1].to_str().unwrap());
    let served = Watched::spawn(&["dashboard", a, b, "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    (served, addr)
}

#[test]
fn finished_runs_are_served_from_their_files() {
    let (_, outs) = two_finished_runs();
    let (served, addr) = serve_finished_runs(outs);
    let s = snapshot(&addr);
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for (view, out) in runs.iter().zip(outs) {
        assert_eq!(view["dir"], out.to_str().unwrap());
        assert!(view["live"].is_null(), "a finished run has no live status");
        let steps = column(&view["curve"], "global_step");
        assert_eq!(steps.last().copied(), Some(6.0 * 128.0), "the curve of {}", out.display());
        assert_eq!(view["info"]["stage"], "teacher");
        assert_eq!(view["stage"], "teacher");
    }
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
}

#[test]
#[cfg_attr(not(has_chromium), ignore = "needs Chromium, which this machine lacks (.ci/run installs it)")]
fn finished_runs_are_overlaid_in_one_chart_in_chromium() {
    let (dir, outs) = two_finished_runs();
    let (served, addr) = serve_finished_runs(outs);
    let dom = rendered_dom(&installed_chromium(), &format!("http://{addr}/"));
    // Both runs' curves are drawn in one chart, named by run.
    let returns = chart(&dom, "return");
    for name in ["a", "b"] {
        let label = format!("{}/{name}: training", dir.file_name().unwrap().to_str().unwrap());
        assert_drawn_from(&dir.join(name).join("curve.csv"), "mean_return", drawn_series(returns, &label), &label);
    }
    // A finished run has no process table.
    assert!(attributes(&dom, "data-pid").is_empty());
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
}

/// Writes a synthetic experiment into `dir`: arm "fast" with seeds 1 and 2 finished and seed 3
/// halfway (its curve is the newest), arm "slow" with seed 1 finished.
fn synthetic_experiment(dir: &Path) {
    let mut config = nets::TrainConfig::default();
    config.ppo.total_timesteps = 10 * 4096;
    for (arm, seed, rows, finished) in
        [("fast", 1, 10, true), ("fast", 2, 10, true), ("slow", 1, 10, true), ("fast", 3, 5, false)]
    {
        let run = dir.join(format!("{arm}-s{seed}"));
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join("config.toml"), toml::to_string(&config).unwrap()).unwrap();
        let slope = if arm == "fast" { 1.0 } else { 0.3 };
        let mut curve = "global_step,wall_s,mean_return,eval_return\n".to_string();
        for i in 1..=rows {
            let eval = if i % 2 == 0 { format!("{}", -8.0 + slope * i as f64) } else { String::new() };
            curve += &format!("{},{},{},{eval}\n", 4096 * i, 2 * i, -10.0 + slope * i as f64 + 0.1 * seed as f64);
        }
        std::fs::write(run.join("curve.csv"), curve).unwrap();
        if finished {
            let eval = serde_json::json!({ "eval": { "episodes": 256, "mean_return": -1.5 * slope, "collision_fraction": 0.02 } });
            std::fs::write(run.join("final-eval.json"), eval.to_string()).unwrap();
        }
        // The unfinished run's curve is the newest.
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_experiment_is_served_with_each_arms_runs_the_one_training_and_its_progress() {
    let (_, dir) = unique("dashboard-experiment");
    synthetic_experiment(&dir);
    let served = Watched::spawn(&["dashboard", dir.to_str().unwrap(), "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    let s = snapshot(&addr);
    let x = &s["experiments"][0];
    let arms: Vec<&str> = x["arms"].as_array().unwrap().iter().map(|a| a["name"].as_str().unwrap()).collect();
    assert_eq!(arms, ["fast", "slow"], "{x}");
    let states: Vec<&str> =
        x["arms"][0]["runs"].as_array().unwrap().iter().map(|r| r["state"].as_str().unwrap()).collect();
    assert_eq!(states, ["finished", "finished", "training"]);
    let slow = x["arms"][1]["runs"][0]["eval"]["mean_return"].as_f64().unwrap();
    assert!((slow + 0.45).abs() < 1e-9, "the slow arm's evaluation: {slow}");
    let training = &x["training"];
    assert_eq!((training["arm"].as_str(), training["seed"].as_u64()), (Some("fast"), Some(3)));
    // 5 of 10 updates in 10 s: as long again to go.
    assert_eq!(training["budget_steps"], 40960);
    assert!((training["eta_s"].as_f64().unwrap() - 10.0).abs() < 1e-9, "{training}");
    assert!(s["runs"].as_array().unwrap().is_empty());
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(not(has_chromium), ignore = "needs Chromium, which this machine lacks (.ci/run installs it)")]
fn an_experiment_page_draws_its_arms_seeds_and_means_in_chromium() {
    let (_, dir) = unique("dashboard-experiment-page");
    synthetic_experiment(&dir);
    let served = Watched::spawn(&["dashboard", dir.to_str().unwrap(), "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    {
        let dom = rendered_dom(&installed_chromium(), &format!("http://{addr}/"));
        assert_eq!(attributes(&dom, "data-arm"), ["fast", "slow"], "the arms' rows");
        assert_eq!(attributes(&dom, "data-training"), ["fast-s3"], "the run being trained");
        for id in ["experiment_train", "experiment_alone"] {
            let chart = chart(&dom, id);
            for seed in ["fast s1", "fast s2", "fast s3", "slow s1"] {
                assert!(chart.contains(&format!("data-series=\"{seed}\"")), "{id}: no thin line of {seed}");
            }
            let (points, _) = drawn_series(chart, "fast (3 seeds)");
            assert!(points >= 2, "{id}: the mean of fast has {points} points");
            assert!(chart.contains("data-band=\"fast (3 seeds)\""), "{id}: no band around the mean of fast");
            assert_nice_axes(chart, id, false);
        }
    }
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Writes a soak-like run into `dir`: an unlimited budget, and files whose learner was killed
/// and restarted after 200 s (its own clock starting again), an actor restarted at 300 s, and
/// 403 s of the run's clock in all.
fn restarted_unlimited_run(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let mut config = nets::TrainConfig::default();
    config.ppo.total_timesteps = u64::MAX / 2;
    std::fs::write(dir.join("runtime-config.toml"), toml::to_string(&config).unwrap()).unwrap();
    let mut curve = "update,global_step,wall_s,mean_return,learner_generation,run_wall_s\n".to_string();
    for i in 1..=20u64 {
        let (generation, run_wall) = (u64::from(i > 10), 20.0 * i as f64 + 3.0);
        let wall = if generation == 0 { run_wall } else { run_wall - 200.0 };
        curve += &format!("{i},{},{wall},{},{generation},{run_wall}\n", 4096 * i, -10.0 + i as f64 * 0.3);
    }
    std::fs::write(dir.join("curve.csv"), curve).unwrap();
    let mut throughput = "run_wall_s,global_step,env_steps_per_s,learner_generation,actor_restarts\n".to_string();
    for i in 1..=20u64 {
        let t = 20.0 * i as f64 + 3.0;
        throughput +=
            &format!("{t},{},{},{},{}\n", 4096 * i, 5000 + 100 * i, u64::from(t > 200.0), u64::from(t > 300.0));
    }
    std::fs::write(dir.join("throughput.csv"), throughput).unwrap();
}

#[test]
#[cfg_attr(not(has_chromium), ignore = "needs Chromium, which this machine lacks (.ci/run installs it)")]
fn a_restarted_unlimited_run_reads_unlimited_its_runs_clock_and_its_restarts_in_chromium() {
    let (_, dir) = unique("dashboard-restarted");
    restarted_unlimited_run(&dir);
    let served = Watched::spawn(&["dashboard", dir.to_str().unwrap(), "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    let dom = rendered_dom(&installed_chromium(), &format!("http://{addr}/"));
    let field = |name: &str| {
        let at = dom.find(&format!("data-field=\"{name}\"")).unwrap_or_else(|| panic!("no field {name} on the page"));
        dom[at..at + dom[at..].find("</tr>").unwrap()].to_string()
    };
    assert!(field("steps").contains("of unlimited"), "the budget: {}", field("steps"));
    assert!(field("total timesteps").contains("unlimited"), "{}", field("total timesteps"));
    assert!(!dom.contains("class=\"bar\""), "a bar for a budget the run does not have");
    // The run's clock (403 s over both learners), not the second learner's own (203 s).
    assert!(field("elapsed").contains("6 min 43 s"), "the elapsed time: {}", field("elapsed"));
    let env = chart(&dom, "env_steps_per_s");
    assert_eq!(attributes(env, "data-marker"), ["learner restarted", "actor restarted"], "the markers");
    assert_eq!(attributes(chart(&dom, "return"), "data-marker"), ["learner restarted"], "the curve's marker");
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Seconds in a duration as the page writes it ("42 s", "6 min 43 s", "1 h 2 min").
fn seconds_of(text: &str) -> f64 {
    let words: Vec<&str> = text.split_whitespace().collect();
    words
        .windows(2)
        .filter_map(|w| {
            let unit = match w[1] {
                "h" => 3600.0,
                "min" => 60.0,
                "s" => 1.0,
                _ => return None,
            };
            Some(w[0].parse::<f64>().ok()? * unit)
        })
        .sum()
}

/// Checks, in Chromium, the dashboard of the finished run in `out` whose learner was killed and
/// restarted once: its elapsed time is the run's clock (`curve.csv`'s `run_wall_s`), not the
/// second learner's own, and its charts mark the restart.
pub(crate) fn assert_the_page_of_a_restarted_run(out: &Path) {
    if cfg!(not(has_chromium)) {
        eprintln!("the page of the restarted run is not checked: this machine lacks Chromium");
        return;
    }
    let served = Watched::spawn(&["dashboard", out.to_str().unwrap(), "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    let dom = rendered_dom(&installed_chromium(), &format!("http://{addr}/"));
    let at = dom.find("data-field=\"elapsed\"").expect("no elapsed field on the page");
    let elapsed = &dom[at..at + dom[at..].find("</tr>").unwrap()];
    // The row's text without its tags: "elapsed" and the duration.
    let text: String =
        elapsed.split('<').filter_map(|part| part.split_once('>').map(|(_, t)| t)).collect::<Vec<_>>().join(" ");
    let shown = seconds_of(&text);
    let run_clock = file_column(&out.join("curve.csv"), "run_wall_s").into_iter().fold(0.0, f64::max);
    let learners_own = *file_column(&out.join("curve.csv"), "wall_s").last().unwrap();
    // The page writes seconds rounded under a minute and whole ones (floored) beyond.
    let as_shown = |s: f64| if s < 60.0 { s.round() } else { s.floor() };
    assert!(
        shown == as_shown(run_clock) && run_clock > learners_own,
        "elapsed on the page {shown} s ({text}); the run's clock {run_clock} s, the last learner's {learners_own} s"
    );
    for id in ["return", "env_steps_per_s"] {
        let markers = attributes(chart(&dom, id), "data-marker");
        assert!(markers.contains(&"learner restarted"), "chart {id}: no learner-restart marker ({markers:?})");
    }
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
}

#[test]
fn a_run_without_a_budget_reads_unlimited_with_no_eta() {
    let (_, dir) = unique("dashboard-unlimited");
    std::fs::create_dir_all(&dir).unwrap();
    // The soak's config: it trains until it is stopped.
    let mut config = nets::TrainConfig::default();
    config.ppo.total_timesteps = u64::MAX / 2;
    assert_eq!(config.budget_steps(), None);
    std::fs::write(dir.join("runtime-config.toml"), toml::to_string(&config).unwrap()).unwrap();
    // A run that has just started: its throughput log has its header only.
    std::fs::write(dir.join("throughput.csv"), "run_wall_s,global_step\n").unwrap();
    let served = Watched::spawn(&["dashboard", dir.to_str().unwrap(), "--addr", "127.0.0.1:0"]);
    let addr = served.dashboard_addr(Duration::from_secs(30));
    let run = &snapshot(&addr)["runs"][0];
    assert_eq!(run["unlimited"], true, "{run}");
    assert!(run["budget_steps"].is_null(), "{run}");
    let fields = run["config"].as_array().unwrap();
    assert!(fields.iter().any(|f| f[0] == "total timesteps" && f[1] == "unlimited"), "{fields:?}");
    assert!(served.interrupt_and_join(Duration::from_secs(10)));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_dashboard_arguments_get_one_line_errors() {
    let cases: [(&[&str], &str); 3] = [
        (&["train", "--dashboard", "0.0.0.0:8600", "--total-timesteps", "1"], "not a loopback address"),
        (&["train", "--dashboard", "localhost", "--total-timesteps", "1"], "not an address and port"),
        (&["dashboard", "/nonexistent/run"], "is neither a run directory"),
    ];
    for (args, expected) in cases {
        let out = Command::new(quadtrack()).args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
    }
}

/// A tmux session on a server of its own, killed when the test ends, however it ends. A server
/// of its own (`-L`) because a client that starts a session just as the last session of a shared
/// server ends can meet that server on its way out ("server exited unexpectedly"), and so that
/// the test never touches a user's sessions.
struct Tmux(String);

impl Tmux {
    /// Runs `command` in a detached session of 200 x 50 characters.
    fn start(name: &str, command: &str) -> Tmux {
        let tmux = Tmux(name.to_string());
        let status = tmux.command().args(["new-session", "-d", "-s", name, "-x", "200", "-y", "50", command]).status();
        assert!(status.expect("tmux starts").success(), "tmux could not start a session");
        tmux
    }

    /// tmux, talking to this session's own server.
    fn command(&self) -> Command {
        let mut command = Command::new("tmux");
        command.args(["-L", &self.0, "-f", "/dev/null"]);
        command
    }

    fn screen(&self) -> String {
        let out = self.command().args(["capture-pane", "-p", "-t", &self.0]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The screen once `marker` is on it.
    fn wait_for(&self, marker: &str, limit: Duration) -> String {
        let start = Instant::now();
        loop {
            let screen = self.screen();
            if screen.contains(marker) {
                return screen;
            }
            assert!(start.elapsed() < limit, "no {marker:?} on the screen after {limit:?}:\n{screen}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.command().arg("kill-server").status();
    }
}

#[test]
#[cfg_attr(not(has_tmux), ignore = "needs tmux, which this machine lacks (.ci/run installs it)")]
fn the_terminal_view_is_a_progress_bar_and_a_status_block_under_tmux() {
    let (run, dir) = unique("terminal");
    let config = tiny_config(&dir, 40, 0);
    let shell = |extra: &str, out: &str, run: &str| {
        format!(
            "{} train --run {run} --config {} --out {} --report-every 0.5 {extra}; echo EXIT=$?; sleep 600",
            quadtrack().display(),
            config.display(),
            dir.join(out).display()
        )
    };
    let session = format!("{run}-view");
    let view = Tmux::start(&session, &shell("", "view", &format!("{run}-a")));
    let screen = view.wait_for("EXIT=", Duration::from_secs(120));
    assert!(screen.contains("EXIT=0"), "{screen}");
    let lines: Vec<&str> = screen.lines().collect();
    let bar = lines.iter().find(|l| l.starts_with("teacher [")).unwrap_or_else(|| panic!("no progress bar:\n{screen}"));
    assert!(bar.contains("5,120/5,120 steps") && bar.contains("ETA"), "{bar}");
    for status in ["  update 40 |", "  env steps/s ", "  chunks "] {
        assert!(lines.iter().any(|l| l.starts_with(status)), "no status line {status:?}:\n{screen}");
    }
    // The updates are in the status block, not one line each.
    assert!(!screen.contains("[learner] update "), "per-update lines under the view:\n{screen}");
    assert!(!screen.contains("| env steps/s"), "throughput lines under the view:\n{screen}");
    assert!(screen.contains("done in"), "{screen}");
    drop(view);

    let lines_session = format!("{run}-lines");
    let plain = Tmux::start(&lines_session, &shell("--log-every 10", "lines", &format!("{run}-b")));
    let screen = plain.wait_for("EXIT=", Duration::from_secs(120));
    assert!(screen.contains("EXIT=0"), "{screen}");
    assert!(screen.contains("[learner] update    40 step"), "--log-every 10 brings the lines back:\n{screen}");
    assert!(!screen.lines().any(|l| l.starts_with("teacher [")), "a bar with --log-every:\n{screen}");
    drop(plain);
    for suffix in ["a", "b"] {
        assert_scope_clean(&format!("{run}-{suffix}"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
