//! A run's router secured by a `--security` file (QUIC with client certificates, and passwords),
//! on this machine's loopback: it admits a host whose certificate its authority signed and whose
//! password it knows, and no other (a stranger's certificate, a wrong password or none, plain
//! TCP); bad security files are refused with one line.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
use serde_json::Value;

use crate::hosts::{join, text, wait_for};
use crate::runtime::{quadtrack, refused, tiny_config, unique};

/// A certificate authority that signs the certificates written by [`Authority::sign`].
struct Authority {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

impl Authority {
    fn new() -> Authority {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        Authority { issuer: CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap() }
    }

    /// Writes `dir/NAME-ca.pem`, `dir/NAME.pem` (for `names`, addresses or host names) and
    /// `dir/NAME.key`.
    fn sign(&self, dir: &Path, name: &str, names: &[&str]) {
        let key = KeyPair::generate().unwrap();
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let certificate = CertificateParams::new(names).unwrap().signed_by(&key, &self.issuer).unwrap();
        std::fs::write(dir.join(format!("{name}-ca.pem")), self.issuer.pem()).unwrap();
        std::fs::write(dir.join(format!("{name}.pem")), certificate.pem()).unwrap();
        std::fs::write(dir.join(format!("{name}.key")), key.serialize_pem()).unwrap();
    }
}

/// Writes the security file `dir/NAME.toml` for the certificate `NAME` with `user`'s password
/// `password` (and, for the router, the users it admits), and returns its path.
fn security_file(dir: &Path, name: &str, user: &str, password: &str, users: Option<&str>) -> PathBuf {
    std::fs::write(dir.join(format!("{name}.password")), format!("{password}\n")).unwrap();
    let mut text = format!(
        "[tls]\nca_certificate = \"{name}-ca.pem\"\ncertificate = \"{name}.pem\"\nprivate_key = \"{name}.key\"\n\n\
         [auth]\nuser = \"{user}\"\npassword_file = \"{name}.password\"\n"
    );
    if let Some(users) = users {
        std::fs::write(dir.join("users"), users).unwrap();
        text.push_str("users_file = \"users\"\n");
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A UDP port (QUIC's) nothing listens on now.
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A child process that is killed if the test ends (or fails) before it does.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_secured_router_admits_the_host_it_knows_and_refuses_strangers() {
    let (run, dir) = unique("secured");
    let authority = Authority::new();
    // The router's certificate names the loopback address the learner and the hosts connect to.
    authority.sign(&dir, "router", &["127.0.0.1"]);
    authority.sign(&dir, "host", &["host-h"]);
    // A stranger's certificate, signed by an authority the router does not trust.
    Authority::new().sign(&dir, "stranger", &["host-s"]);
    let users = "learner:learner-secret\nactors:actors-secret\n";
    let router = security_file(&dir, "router", "learner", "learner-secret", Some(users));
    let host = security_file(&dir, "host", "actors", "actors-secret", None);
    let stranger = security_file(&dir, "stranger", "actors", "actors-secret", None);
    std::fs::copy(dir.join("host.pem"), dir.join("guess.pem")).unwrap();
    std::fs::copy(dir.join("host.key"), dir.join("guess.key")).unwrap();
    std::fs::copy(dir.join("host-ca.pem"), dir.join("guess-ca.pem")).unwrap();
    let guess = security_file(&dir, "guess", "actors", "a-guess", None);
    let no_password = dir.join("no-password.toml");
    let tls_only = text(&host);
    std::fs::write(&no_password, &tls_only[..tls_only.find("[auth]").unwrap()]).unwrap();

    let port = free_port();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let config = tiny_config(&dir, 1_000_000, 3);
    let (out, log) = (dir.join("run"), dir.join("learner-host.log"));
    let mut learner_host = Reaped(
        Command::new(quadtrack())
            .args(["train", "--run", &run, "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .args([
                "--actors",
                "1",
                "--listen",
                &endpoint,
                "--security",
                router.to_str().unwrap(),
                "--report-every",
                "1",
            ])
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(dir.join("learner-host.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    let both = || text(&log) + &text(&dir.join("learner-host.err"));
    wait_for("the learner's host listening", Duration::from_secs(60), || {
        both().contains("listening for remote actors")
    });
    // The learner process itself reached its router over QUIC with its password: the run trains.
    wait_for("the local actor training", Duration::from_secs(60), || text(&out.join("curve.csv")).lines().count() > 2);

    let actors = |security: Option<&Path>, endpoint: &str, name: &str| {
        let mut args = vec!["actors", "--connect", endpoint, "--actors", "1", "--host", name, "--wait-s", "0"];
        let host_out = dir.join(format!("host-{name}"));
        args.extend(["--out", host_out.to_str().unwrap()]);
        let file;
        if let Some(security) = security {
            file = security.to_str().unwrap().to_string();
            args.extend(["--security", &file]);
        }
        args.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    let plain = format!("tcp/127.0.0.1:{port}");
    // The learner's own port, the next one, where remote actors connect straight to it, is
    // secured as the router's: going there instead of the router gets a stranger nowhere.
    let learner = format!("quic/127.0.0.1:{}", port + 1);
    assert!(
        std::net::UdpSocket::bind(("127.0.0.1", port + 1)).is_err(),
        "the learner listens on the router's port + 1, so the refusals there are its own"
    );
    for (security, endpoint, who) in [
        (Some(stranger.as_path()), &endpoint, "a stranger's certificate"),
        (Some(guess.as_path()), &endpoint, "a wrong password"),
        (Some(no_password.as_path()), &endpoint, "no password"),
        (None, &plain, "plain TCP"),
        (Some(stranger.as_path()), &learner, "a stranger's certificate at the learner's port"),
        (Some(guess.as_path()), &learner, "a wrong password at the learner's port"),
    ] {
        let args = actors(security, endpoint, "s");
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let stderr = refused(&args);
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{who}: {stderr}");
        assert!(lines[0].starts_with(&format!("quadtrack: connecting failed: {endpoint}")), "{who}: {stderr}");
    }
    assert!(!both().contains("host s joined"), "a refused host joined:\n{}", both());

    let args = actors(Some(&host), &endpoint, "h");
    let host_log = dir.join("host-h.log");
    let mut admitted = Reaped(
        Command::new(quadtrack())
            .args(&args)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&host_log).unwrap())
            .stderr(std::fs::File::create(dir.join("host-h.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    wait_for("host h joining", Duration::from_secs(60), || both().contains("host h joined"));
    let remote_steps = || {
        text(&out.join("throughput.csv"))
            .lines()
            .skip(1)
            .filter(|r| r.split(',').nth(3).is_some_and(|v| v.parse::<f64>().unwrap_or(0.0) > 0.0))
            .count()
    };
    wait_for("host h's steps in throughput.csv", Duration::from_secs(60), || remote_steps() >= 2);

    nix::sys::signal::kill(nix::unistd::Pid::from_raw(learner_host.0.id() as i32), nix::sys::signal::Signal::SIGTERM)
        .unwrap();
    assert!(
        join(&mut learner_host.0, Duration::from_secs(90), &log).success(),
        "the learner's host failed:\n{}",
        both()
    );
    assert!(
        join(&mut admitted.0, Duration::from_secs(60), &host_log).success(),
        "host h failed:\n{}",
        text(&dir.join("host-h.err"))
    );
    let summary: Value = serde_json::from_str(&text(&out.join("runtime-summary.json"))).unwrap();
    let hosts = summary["remote_hosts"].as_array().unwrap();
    let names: Vec<&str> = hosts.iter().filter_map(|h| h["name"].as_str()).collect();
    assert_eq!(names, ["h"], "only the admitted host is in the run");
    let learner: Value = serde_json::from_str(&text(&out.join("summaries").join("learner.json"))).unwrap();
    let id = hosts[0]["actor_ids"][0].as_u64().unwrap();
    let received = learner["by_actor"][id.to_string()]["received"].as_u64().unwrap();
    assert!(received > 0, "the learner trained on host h's chunks: {}", learner["by_actor"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_security_files_and_endpoints_that_do_not_fit_them_get_one_line_errors() {
    let (_, dir) = unique("security-files");
    Authority::new().sign(&dir, "host", &["host-h"]);
    let good = security_file(&dir, "host", "actors", "secret", None);
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    };
    let tls_only = "[tls]\nca_certificate = \"host-ca.pem\"\ncertificate = \"host.pem\"\nprivate_key = \"host.key\"\n";
    std::fs::write(dir.join("empty"), "").unwrap();
    let cases = [
        (write("unknown.toml", "[tsl]\n"), "quic/127.0.0.1:7447", "unknown field `tsl`"),
        (dir.join("absent.toml").to_str().unwrap().to_string(), "quic/127.0.0.1:7447", "cannot read config"),
        (
            write("no-cert.toml", &tls_only.replace("host.pem", "missing.pem")),
            "quic/127.0.0.1:7447",
            "`tls.certificate`: cannot read",
        ),
        (write("not-pem.toml", &tls_only.replace("host.key", "empty")), "quic/127.0.0.1:7447", "`tls.private_key`: "),
        (
            write("no-password.toml", "[auth]\nuser = \"actors\"\npassword_file = \"empty\"\n"),
            "tcp/127.0.0.1:7447",
            "no password on its first line",
        ),
        (
            write("bad-user.toml", "[auth]\nuser = \"a:b\"\npassword_file = \"host.password\"\n"),
            "tcp/127.0.0.1:7447",
            "`auth.user`",
        ),
        (
            good.to_str().unwrap().to_string(),
            "tcp/127.0.0.1:7447",
            "has a [tls] table but the endpoint tcp/127.0.0.1:7447 is plain TCP",
        ),
    ];
    for (file, endpoint, says) in &cases {
        let stderr = refused(&["actors", "--connect", endpoint, "--security", file, "--wait-s", "0"]);
        let lines: Vec<&str> = stderr.lines().collect();
        assert!(lines.len() == 1 && lines[0].contains(says), "{file}: expected {says:?}, got {stderr}");
    }
    let stderr = refused(&["actors", "--connect", "quic/127.0.0.1:7447", "--wait-s", "0"]);
    assert!(stderr.contains("needs a security file with a [tls] table"), "{stderr}");
    // A router with passwords must know whom to admit; nothing of the run is written first.
    let out = dir.join("run");
    let listen = ["train", "--listen", "quic/127.0.0.1:7447", "--security", good.to_str().unwrap()];
    let stderr = refused(&[&listen[..], &["--out", out.to_str().unwrap()]].concat());
    assert!(stderr.lines().count() == 1 && stderr.contains("`auth.users_file` is required"), "{stderr}");
    assert!(!out.exists(), "a refused run wrote {}", out.display());
    let _ = std::fs::remove_dir_all(&dir);
}
