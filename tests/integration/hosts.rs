//! Runs across hosts, on one machine: each "host" is a network namespace with its own view of
//! the filesystem (its own `/dev/shm` and iceoryx2 root, so shared memory cannot join them), the
//! hosts joined by veth pairs with addresses from the documentation range 192.0.2.0/24. The
//! learner's host runs `quadtrack train --listen` with one local actor; two other hosts run
//! `quadtrack actors --connect`. Needs root (namespaces); skips, saying why, where they cannot
//! be made. No traffic leaves the machine: the namespaces have no route out.

use std::fs::File;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use orchestrator::measure::netns::{End, Namespace, veth};
use std::time::{Duration, Instant};

use serde_json::Value;
use sim::TomlConfig;

use crate::runtime::{quadtrack, refused, tiny_config, unique};

/// The learner's host `tag-l` and the first `N - 1` of the remote hosts `tag-a`, `tag-b`, each
/// joined to the learner's by a veth pair: 192.0.2.1 <-> .2 (a) and 192.0.2.5 <-> .6 (b).
fn make_hosts<const N: usize>(tag: &str) -> Result<[Namespace; N], String> {
    if let Some(why) = orchestrator::measure::netns::unavailable() {
        return Err(why);
    }
    let remotes = [("a", "192.0.2.1/30", "192.0.2.2/30"), ("b", "192.0.2.5/30", "192.0.2.6/30")];
    assert!((1..=remotes.len() + 1).contains(&N), "a learner's host and at most {} remote ones", remotes.len());
    let mut hosts = vec![Namespace::create(&format!("{tag}-l"))?];
    for &(suffix, near_address, far_address) in &remotes[..N - 1] {
        let far = Namespace::create(&format!("{tag}-{suffix}"))?;
        veth(
            &End { namespace: Some(&hosts[0]), device: format!("{tag}l{suffix}"), address: near_address },
            &End { namespace: Some(&far), device: format!("{tag}{suffix}l"), address: far_address },
        )?;
        hosts.push(far);
    }
    Ok(hosts.try_into().unwrap_or_else(|_| unreachable!("N hosts were made")))
}

/// Starts `quadtrack ARGS` on host `ns` with its own `/dev/shm` and `/tmp/qt` (`ip netns exec`
/// gives the command a mount namespace of its own; the tmpfs mounts stay in it). Its output goes
/// to `log`; when it ends, what is left in those two directories is written to `leftovers`.
fn on_host(ns: &Namespace, args: &[&str], log: &Path, leftovers: &Path) -> Child {
    std::fs::create_dir_all("/tmp/qt").unwrap();
    let script = r#"mount -t tmpfs -o mode=0700 qt-shm /dev/shm && mount -t tmpfs -o mode=0700 qt-root /tmp/qt || exit 97
"$0" "$@"; rc=$?
ls -A /dev/shm /tmp/qt | grep -v -e '^/' -e '^$' > "$QT_LEFTOVERS"
exit $rc"#;
    let out = File::create(log).unwrap();
    ns.command("sh")
        .args(["-c", script])
        .arg(quadtrack())
        .args(args)
        .env("QT_LEFTOVERS", leftovers)
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .expect("ip netns exec starts")
}

/// Waits until `done`, failing the test after `limit`, and says how long it took.
pub(crate) fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "{what} did not happen within {limit:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
    eprintln!("{what}: after {:.1} s", start.elapsed().as_secs_f64());
}

/// The file's text, empty while it does not exist.
pub(crate) fn text(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&text(path)).unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), text(path)))
}

/// Host `host`'s remote actors' rate in a throughput line (`| remote: a 1 actors 11339/s, b gone`).
fn remote_rate(line: &str, host: &str) -> f64 {
    let Some((_, remote)) = line.split_once("| remote: ") else { return 0.0 };
    remote
        .split(", ")
        .find_map(|entry| entry.strip_prefix(host)?.strip_prefix(' '))
        .and_then(|entry| entry.split_whitespace().nth(2)?.strip_suffix("/s")?.parse().ok())
        .unwrap_or(0.0)
}

/// The learner's rate in a throughput line (`| learner 28821 samples/s, ...`).
fn learner_rate(line: &str) -> Option<f64> {
    line.split_once("| learner ")?.1.split_whitespace().next()?.parse().ok()
}

/// The pid of the `quadtrack COMMAND` process on host `ns`.
fn pid_of(ns: &Namespace, command: &str) -> Option<nix::unistd::Pid> {
    ns.pids()
        .into_iter()
        .find(|pid| {
            let cmdline = text(Path::new(&format!("/proc/{pid}/cmdline")));
            let args: Vec<&str> = cmdline.split('\0').collect();
            args[0].ends_with("quadtrack") && args.get(1) == Some(&command)
        })
        .map(nix::unistd::Pid::from_raw)
}

/// Fails if a namespace or veth whose name holds `tag` is still on the machine 30 s after the
/// namespaces were deleted. The kernel destroys a deleted namespace's devices, and with them the
/// peers of its veths, in the background, later on a busy machine.
fn assert_no_namespace_or_veth_left(tag: &str) {
    let ip =
        |args: &[&str]| String::from_utf8_lossy(&Command::new("ip").args(args).output().unwrap().stdout).into_owned();
    let namespaces = ip(&["netns", "list"]);
    assert!(!namespaces.contains(tag), "namespaces remain: {namespaces}");
    wait_for("the deleted namespaces' veths to go", Duration::from_secs(30), || !ip(&["link"]).contains(tag));
}

fn count(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("no count {key} in {v}"))
}

/// Waits for a child for at most `limit`; kills it (and fails the test, showing `log`) if it
/// takes longer.
pub(crate) fn join(child: &mut Child, limit: Duration, log: &Path) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{} did not end within {limit:?}:\n{}", log.display(), text(log));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn actors_on_two_other_hosts_join_over_zenoh_and_come_back_after_a_kill_and_a_network_cut() {
    let (run, dir) = unique("hosts");
    // Each test's tag ends in its own letter, so that neither is a prefix of the other's names.
    let tag = format!("qt{}h", std::process::id() % 100_000);
    let [host_l, ns_a, ns_b] = match make_hosts(&tag) {
        Ok(hosts) => hosts,
        Err(why) => {
            eprintln!("skipped: cannot make network namespaces ({why})");
            return;
        }
    };
    // Long enough that the test ends it (SIGTERM) once everything it checks has happened.
    let config = tiny_config(&dir, 1_000_000, 3);
    let (out, log_l) = (dir.join("run"), dir.join("learner-host.log"));
    let (left_l, left_a, left_b) = (dir.join("left-l"), dir.join("left-a"), dir.join("left-b"));
    let mut learner_host = on_host(
        &host_l,
        &[
            "train",
            "--run",
            &run,
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--actors",
            "1",
            "--listen",
            "tcp/0.0.0.0:7447",
            "--report-every",
            "1",
        ],
        &log_l,
        &left_l,
    );
    wait_for("the learner's host listening", Duration::from_secs(60), || {
        text(&log_l).contains("listening for remote actors")
    });
    let remote = |ns: &Namespace, host: &str, endpoint: &str, log: &Path, leftovers: &Path| {
        let out = dir.join(format!("host-{host}"));
        let args = ["actors", "--connect", endpoint, "--actors", "1", "--host", host, "--out", out.to_str().unwrap()];
        on_host(ns, &args, log, leftovers)
    };
    let (log_a, log_b, log_b2) = (dir.join("host-a.log"), dir.join("host-b.log"), dir.join("host-b2.log"));
    let mut host_a = remote(&ns_a, "a", "tcp/192.0.2.1:7447", &log_a, &left_a);
    let mut host_b = remote(&ns_b, "b", "tcp/192.0.2.5:7447", &log_b, &left_b);
    let remote_rows = || {
        text(&out.join("throughput.csv"))
            .lines()
            .skip(1)
            .filter(|r| r.split(',').nth(3).is_some_and(|v| v.parse::<f64>().unwrap_or(0.0) > 0.0))
            .count()
    };
    wait_for("both hosts joining", Duration::from_secs(60), || {
        let log = text(&log_l);
        log.contains("host a joined") && log.contains("host b joined")
    });
    wait_for("remote steps in throughput.csv", Duration::from_secs(60), || remote_rows() >= 2);

    // Host b disappears at once, every process on it killed; then it comes back under its name.
    ns_b.kill_all();
    let _ = host_b.wait();
    wait_for("host b's loss seen", Duration::from_secs(30), || text(&log_l).contains("host b is gone"));
    let mut host_b2 = remote(&ns_b, "b", "tcp/192.0.2.5:7447", &log_b2, &left_b);
    wait_for("host b back", Duration::from_secs(60), || text(&log_l).matches("host b joined").count() == 2);
    wait_for("host b's new actor training", Duration::from_secs(60), || {
        text(&log_b2).contains("joined run") && remote_rows() >= 5
    });

    // Host a's network goes for longer than zenoh's lease (10 s): the router closes its links
    // and what they had in flight is lost. When the network is back host a joins again, and its
    // actor, no longer waiting for the lost chunks, trains on.
    let device_a = format!("{tag}al");
    let set_link = |state: &str| {
        let done = ns_a.command("ip").args(["link", "set", &device_a, state]).status().unwrap().success();
        assert!(done, "ip link set {device_a} {state} on host a");
    };
    set_link("down");
    wait_for("host a's loss seen", Duration::from_secs(30), || text(&log_l).contains("host a is gone"));
    set_link("up");
    wait_for("host a back", Duration::from_secs(60), || text(&log_l).matches("host a joined").count() == 2);
    let seen = text(&log_l).len();
    wait_for("host a's actor training again", Duration::from_secs(60), || {
        text(&log_l)[seen..].lines().filter(|line| remote_rate(line, "a") > 0.0).count() >= 2
    });
    std::thread::sleep(Duration::from_secs(2));

    // The run ends as a user ends it: SIGTERM to the learner host's orchestrator.
    let orchestrator = pid_of(&host_l, "train").expect("the orchestrator runs on the learner's host");
    nix::sys::signal::kill(orchestrator, nix::sys::signal::Signal::SIGTERM).unwrap();
    let status = join(&mut learner_host, Duration::from_secs(90), &log_l);
    assert!(status.success(), "the learner's host failed:\n{}", text(&log_l));
    for (child, log) in [(&mut host_a, &log_a), (&mut host_b2, &log_b2)] {
        let status = join(child, Duration::from_secs(60), log);
        assert!(status.success(), "a remote host failed:\n{}", text(log));
    }

    // Every host saw the others only through the network, and each cleaned up after itself.
    for leftovers in [&left_l, &left_a, &left_b] {
        assert_eq!(text(leftovers), "", "files left in a host's /dev/shm or /tmp/qt ({})", leftovers.display());
    }
    let log = text(&log_l);
    assert!(log.contains("remote: a 1 actors"), "the throughput line lists the remote hosts:\n{log}");

    // The accounting, actor by actor, across hosts: id 0 is the local actor; the remote hosts
    // got 1 and 2, in the order they joined.
    let summary = json(&out.join("runtime-summary.json"));
    let hosts_seen = summary["remote_hosts"].as_array().unwrap();
    let host = |name: &str| {
        hosts_seen.iter().find(|h| h["name"] == name).unwrap_or_else(|| panic!("{name} in {hosts_seen:?}"))
    };
    assert_eq!((count(host("a"), "joins"), count(host("a"), "losses")), (2, 1));
    assert_eq!((count(host("b"), "joins"), count(host("b"), "losses")), (2, 1));
    let id_of = |name: &str| host(name)["actor_ids"][0].as_u64().unwrap() as u32;
    let (id_a, id_b) = (id_of("a"), id_of("b"));
    assert_eq!([id_a.min(id_b), id_a.max(id_b)], [1, 2], "the remote hosts' actor ids follow the local one's");
    let learner = json(&out.join("summaries").join("learner.json"));
    // Only host a's lost chunks can be missing (gaps in its sequence); a killed actor's last ones
    // leave no gap, as no later chunk of that process follows.
    let missing = |id: u32| count(&learner["by_actor"][id.to_string()], "missing");
    assert_eq!(count(&learner["metrics"], "chunks_missing"), missing(id_a));
    assert_eq!(count(&learner["metrics"], "chunks_rejected"), 0);
    let counted = |id: u32| {
        let c = &learner["by_actor"][id.to_string()];
        ["received", "stale", "unused", "rejected", "orphaned"].iter().map(|k| count(c, k)).sum::<u64>()
    };
    let processes = summary["actor_processes"].as_array().unwrap();
    let of_actor =
        |id: u32| processes.iter().filter(move |m| count(m, "actor_id") == u64::from(id)).collect::<Vec<_>>();
    let local = of_actor(0);
    assert_eq!(local.len(), 1);
    assert_eq!(count(local[0], "host"), 0);
    assert_eq!(count(local[0], "chunks_sent"), counted(0), "the local actor's chunks");
    let final_of =
        |host: &str, id: u32| json(&dir.join(format!("host-{host}/summaries/actor-{id}-0.json")))["metrics"].clone();
    let a = final_of("a", id_a);
    assert_eq!(
        count(&a, "chunks_sent"),
        counted(id_a) + missing(id_a),
        "host a's chunks: sent = received + stale + unused + lost with its link"
    );
    // A remote actor starts a chunk only when the learner has taken all but one of those it sent
    // (runtime.remote_actor_run_ahead), so a broken link loses at most that many.
    let in_flight = nets::TrainConfig::default().runtime.remote_actor_run_ahead;
    assert!(missing(id_a) <= in_flight, "host a lost {} chunks with its link", missing(id_a));
    assert!(count(&a, "weights_taken") >= 2, "host a's actor took up new weights: {a}");
    assert!(of_actor(id_a).iter().all(|m| count(m, "host") == count(host("a"), "index")), "host a's counters name it");
    // Host b: its first actor was killed with chunks in flight (at most in_flight of them, lost),
    // and its last counters are up to half a second old; its second ended cleanly.
    let b2 = final_of("b", id_b);
    let b_processes = of_actor(id_b);
    assert_eq!(b_processes.len(), 2, "host b's two actor processes: {b_processes:?}");
    let first = b_processes.iter().find(|m| count(m, "pid") != count(&b2, "pid")).expect("the killed actor's counters");
    assert!(count(&b2, "weights_taken") >= 2 && count(&b2, "chunks_sent") > 0, "host b's new actor trained: {b2}");
    assert!(
        counted(id_b) + in_flight + 1 >= count(&b2, "chunks_sent") + count(first, "chunks_sent"),
        "host b's chunks: counted {}, sent {} + {}",
        counted(id_b),
        count(first, "chunks_sent"),
        count(&b2, "chunks_sent")
    );
    // The killed actor's counters are up to half a second old, and in half a second an actor of
    // the tiny task sends a hundred chunks or more on a fast machine: a tenth of what host b
    // sent bounds that, and still catches chunks counted twice.
    let sent_b = count(&b2, "chunks_sent") + count(first, "chunks_sent");
    assert!(
        counted(id_b) <= sent_b + (sent_b / 10).max(50),
        "host b's chunks counted beyond what was sent: counted {}, sent {} + {}",
        counted(id_b),
        count(first, "chunks_sent"),
        count(&b2, "chunks_sent")
    );

    // Nothing of the test remains: namespaces and their veths go with the guard.
    drop((host_l, ns_a, ns_b));
    assert_no_namespace_or_veth_left(&tag);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_endpoints_and_unreachable_routers_get_one_line_errors() {
    for (args, says) in [
        (&["actors", "--connect", "tcp/127.0.0.1"][..], "no port"),
        (&["actors", "--connect", "udp/127.0.0.1:7447"][..], "only the tcp and quic transports"),
        (&["actors", "--connect", "tcp/127.0.0.1:0"][..], "port 0"),
        (&["train", "--listen", "tcp/:7447"][..], "not an address"),
        (&["train", "--listen", "tcp/0.0.0.0:65535"][..], "leaves no port for the learner"),
        (&["actors", "--connect", "tcp/127.0.0.1:65535"][..], "leaves no port for the learner"),
    ] {
        let stderr = refused(args);
        assert!(stderr.lines().next().is_some_and(|l| l.contains(says)), "{args:?}: {stderr}");
    }
    // Nothing listens on port 1: a clear line after the wait, with no source paths of zenoh's.
    let stderr = refused(&["actors", "--connect", "tcp/127.0.0.1:1", "--wait-s", "0"]);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(lines[0].starts_with("quadtrack: connecting failed: tcp/127.0.0.1:1"), "{stderr}");
    assert!(!lines[0].contains(".rs"), "{stderr}");
}

#[test]
fn remote_actors_find_a_restarted_learner_at_its_port_and_train_with_it() {
    let (run, dir) = unique("hosts-restart");
    let tag = format!("qt{}r", std::process::id() % 100_000);
    let [host_l, ns_a] = match make_hosts(&tag) {
        Ok(hosts) => hosts,
        Err(why) => {
            eprintln!("skipped: cannot make network namespaces ({why})");
            return;
        }
    };
    let path = tiny_config(&dir, 1_000_000, 3);
    let mut config = nets::TrainConfig::read(&path).unwrap();
    config.run.checkpoint_every = 20;
    config.runtime.learner_restarts = 1;
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let (out, log_l, log_a) = (dir.join("run"), dir.join("learner-host.log"), dir.join("host-a.log"));
    let (left_l, left_a) = (dir.join("left-l"), dir.join("left-a"));
    // Every actor of the run is remote, so the restarted learner trains only if they find it.
    let train = [
        "train",
        "--run",
        &run,
        "--config",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--actors",
        "0",
        "--listen",
        "tcp/0.0.0.0:7447",
        "--report-every",
        "1",
    ];
    let mut learner_host = on_host(&host_l, &train, &log_l, &left_l);
    wait_for("the learner's host listening", Duration::from_secs(60), || {
        text(&log_l).contains("listening for remote actors")
    });
    let host_out = dir.join("host-a");
    let mut host_a = on_host(
        &ns_a,
        &[
            "actors",
            "--connect",
            "tcp/192.0.2.1:7447",
            "--actors",
            "2",
            "--host",
            "a",
            "--out",
            host_out.to_str().unwrap(),
        ],
        &log_a,
        &left_a,
    );
    // Two throughput lines after `seen` (an offset into the log) in which the learner trained on
    // samples, all of them from host a.
    let trains_after = |seen: usize| {
        let log = text(&log_l);
        log.get(seen..).is_some_and(|lines| {
            lines
                .lines()
                .filter(|line| learner_rate(line).is_some_and(|rate| rate > 0.0) && remote_rate(line, "a") > 0.0)
                .count()
                >= 2
        })
    };
    wait_for("host a's actors training", Duration::from_secs(90), || trains_after(0));
    let learner = pid_of(&host_l, "learner").expect("the learner runs on the learner's host");
    nix::sys::signal::kill(learner, nix::sys::signal::Signal::SIGKILL).unwrap();
    wait_for("the learner restarted", Duration::from_secs(30), || text(&log_l).contains("restarting it (1/1)"));
    let seen = text(&log_l).find("restarting it (1/1)").unwrap();
    wait_for("host a's actors training with the new learner", Duration::from_secs(90), || trains_after(seen));

    let orchestrator = pid_of(&host_l, "train").expect("the orchestrator runs on the learner's host");
    nix::sys::signal::kill(orchestrator, nix::sys::signal::Signal::SIGTERM).unwrap();
    let status = join(&mut learner_host, Duration::from_secs(90), &log_l);
    assert!(status.success(), "the learner's host failed:\n{}", text(&log_l));
    let status = join(&mut host_a, Duration::from_secs(60), &log_a);
    assert!(status.success(), "host a failed:\n{}", text(&log_a));
    for leftovers in [&left_l, &left_a] {
        assert_eq!(text(leftovers), "", "files left in a host's /dev/shm or /tmp/qt ({})", leftovers.display());
    }

    // The second learner took chunks from both remote actors, which act with its policy.
    let second = json(&out.join("summaries").join("learner-1.json"));
    let by_actor = second["by_actor"].as_object().unwrap_or_else(|| panic!("by_actor in {second}"));
    let received: Vec<u64> = by_actor.values().map(|c| count(c, "received")).collect();
    assert!(received.len() == 2 && received.iter().all(|&n| n > 0), "the new learner's chunks by actor: {by_actor:?}");
    assert_eq!(count(&second["metrics"], "chunks_rejected"), 0);
    for id in by_actor.keys() {
        let actor = json(&host_out.join(format!("summaries/actor-{id}-0.json")))["metrics"].clone();
        assert_eq!(count(&actor, "generation"), 1, "actor {id} acts with the new learner's policy: {actor}");
    }

    drop((host_l, ns_a));
    assert_no_namespace_or_veth_left(&tag);
    let _ = std::fs::remove_dir_all(&dir);
}
