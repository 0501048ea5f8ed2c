//! Network namespaces joined by veth pairs: other "hosts" on this machine, for `bench ipc
//! --zenoh` and the tests of runs across hosts. Made with the `ip` and `tc` commands (as root);
//! every namespace is deleted, with its veths and anything still running in it, when its value
//! is dropped.

use std::process::Command;

/// Why namespaces cannot be made here, if they cannot.
pub fn unavailable() -> Option<String> {
    if !nix::unistd::geteuid().is_root() {
        return Some("not root: network namespaces need CAP_SYS_ADMIN".into());
    }
    match Command::new("ip").arg("-V").output() {
        Ok(out) if out.status.success() => None,
        _ => Some("the ip command (iproute2) is not installed".into()),
    }
}

/// Runs `program args`, returning its error output as the error.
fn run(program: &str, args: &[&str]) -> Result<(), String> {
    let out = Command::new(program).args(args).output().map_err(|e| format!("{program} cannot run: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{program} {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// A network namespace, up with its loopback; deleted on drop.
#[derive(Debug)]
pub struct Namespace {
    name: String,
}

impl Namespace {
    /// Creates namespace `name` (at most 15 characters are used in device names derived from it
    /// by the callers, so keep it short).
    pub fn create(name: &str) -> Result<Namespace, String> {
        run("ip", &["netns", "add", name])?;
        let namespace = Namespace { name: name.into() };
        run("ip", &["-n", name, "link", "set", "lo", "up"])?;
        Ok(namespace)
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The processes running in it.
    pub fn pids(&self) -> Vec<i32> {
        let out = Command::new("ip").args(["netns", "pids", &self.name]).output();
        out.map(|o| String::from_utf8_lossy(&o.stdout).split_whitespace().filter_map(|p| p.parse().ok()).collect())
            .unwrap_or_default()
    }

    /// Kills every process in it at once, as a host that loses power.
    pub fn kill_all(&self) {
        for pid in self.pids() {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL);
        }
    }

    /// `program` to run inside it (`ip netns exec`, which also gives the program a mount
    /// namespace of its own).
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.name]).arg(program);
        command
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        self.kill_all();
        let _ = run("ip", &["netns", "del", &self.name]);
    }
}

/// One end of a veth pair: a namespace (None: this process's own) and a device with an address
/// (`ADDR/PREFIX`).
pub struct End<'a> {
    /// Where the device lives.
    pub namespace: Option<&'a Namespace>,
    /// The device's name (at most 15 characters).
    pub device: String,
    /// Its address with prefix length.
    pub address: &'a str,
}

fn ip_in(namespace: Option<&Namespace>, args: &[&str]) -> Result<(), String> {
    match namespace {
        Some(ns) => run("ip", &[&["-n", ns.name()], args].concat()),
        None => run("ip", args),
    }
}

/// Joins `a` and `b` by a veth pair, addressed and up. A pair with an end in this process's
/// namespace is deleted with the other end's namespace.
pub fn veth(a: &End<'_>, b: &End<'_>) -> Result<(), String> {
    let mut add = vec!["link", "add", a.device.as_str()];
    if let Some(ns) = a.namespace {
        add.extend(["netns", ns.name()]);
    }
    add.extend(["type", "veth", "peer", "name", b.device.as_str()]);
    if let Some(ns) = b.namespace {
        add.extend(["netns", ns.name()]);
    }
    run("ip", &add)?;
    for end in [a, b] {
        ip_in(end.namespace, &["addr", "add", end.address, "dev", &end.device])?;
        ip_in(end.namespace, &["link", "set", &end.device, "up"])?;
    }
    Ok(())
}

/// Limits what `device` sends to `rate` (tc's token bucket filter, for example "1gbit"), or
/// removes the limit with None.
pub fn limit_rate(namespace: Option<&Namespace>, device: &str, rate: Option<&str>) -> Result<(), String> {
    let ns: Vec<&str> = namespace.map_or_else(Vec::new, |ns| vec!["-n", ns.name()]);
    // Removing a limit that is not there fails harmlessly.
    let _ = run("tc", &[&ns[..], &["qdisc", "del", "dev", device, "root"]].concat());
    match rate {
        Some(rate) => run(
            "tc",
            &[
                &ns[..],
                &["qdisc", "add", "dev", device, "root", "tbf", "rate", rate, "burst", "1mb", "latency", "50ms"],
            ]
            .concat(),
        ),
        None => Ok(()),
    }
}
