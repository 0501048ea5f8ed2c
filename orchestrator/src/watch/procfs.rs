//! What the kernel says of a process: its state, CPU time, resident memory and open
//! descriptors, read from `/proc`; and of the machine, how much of its CPU time a hypervisor
//! gave to other guests. The one reader of those files, for the hung-process report, the soak's
//! samples, the dashboard's process table and the benchmarks' steal figures.

/// A process's scheduling state, from `/proc/PID/stat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcState {
    /// On a CPU or ready to be.
    Running,
    /// Waiting for an event (the normal state of a process that waits for data).
    Sleeping,
    /// In uninterruptible sleep (usually IO).
    UninterruptibleSleep,
    /// Stopped by a signal (SIGSTOP) or a tracer.
    Stopped,
    /// Exited, not yet reaped by its parent.
    Zombie,
    /// Any other state the kernel reports.
    Other,
}

impl std::fmt::Display for ProcState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ProcState::Running => "running",
            ProcState::Sleeping => "sleeping",
            ProcState::UninterruptibleSleep => "in uninterruptible sleep",
            ProcState::Stopped => "stopped",
            ProcState::Zombie => "exited, not yet reaped",
            ProcState::Other => "in another state",
        })
    }
}

/// One reading of a live process.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcSample {
    /// Its scheduling state.
    pub state: ProcState,
    /// User plus system CPU time so far, seconds.
    pub cpu_s: f64,
    /// Resident memory, kB.
    pub rss_kb: u64,
    /// Open file descriptors.
    pub fds: u64,
}

/// Clock ticks per second of `/proc/PID/stat`'s times (`sysconf(_SC_CLK_TCK)`).
fn ticks_per_s() -> f64 {
    match nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK) {
        Ok(Some(ticks)) if ticks > 0 => ticks as f64,
        _ => 100.0,
    }
}

/// Reads `pid`, or None when it is gone (or not readable by this user).
pub fn sample(pid: u32) -> Option<ProcSample> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name in parentheses may hold spaces and parentheses: the fields follow the last one.
    let fields: Vec<&str> = stat.rsplit_once(") ")?.1.split_whitespace().collect();
    let state = match fields.first()?.chars().next()? {
        'R' => ProcState::Running,
        'S' | 'I' => ProcState::Sleeping,
        'D' => ProcState::UninterruptibleSleep,
        'T' | 't' => ProcState::Stopped,
        'Z' | 'X' => ProcState::Zombie,
        _ => ProcState::Other,
    };
    // utime and stime are fields 14 and 15 of stat; the state is field 3, here at index 0.
    let ticks = |i: usize| fields.get(i).and_then(|t| t.parse::<u64>().ok()).unwrap_or(0);
    let cpu_s = (ticks(11) + ticks(12)) as f64 / ticks_per_s();
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let rss_kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|kb| kb.parse().ok())
        .unwrap_or(0);
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |dir| dir.count() as u64);
    Some(ProcSample { state, cpu_s, rss_kb, fds })
}

/// The machine's CPU time so far, over all cores, from the first line of `/proc/stat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTimes {
    /// Ticks the hypervisor ran other guests on this machine's virtual CPUs while they had work
    /// (steal).
    stolen: u64,
    /// Ticks the virtual CPUs ran this machine's work: user, nice, system, irq and softirq.
    busy: u64,
    /// Ticks of every kind, steal included.
    total: u64,
}

impl CpuTimes {
    /// Reads them now, or None without a readable `/proc/stat`.
    pub fn now() -> Option<CpuTimes> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let line = stat.lines().next()?.strip_prefix("cpu ")?;
        // user nice system idle iowait irq softirq steal guest guest_nice: guest time is also
        // counted in user and nice, so the sum stops at steal.
        let ticks: Vec<u64> = line.split_whitespace().take(8).map(|t| t.parse().ok()).collect::<Option<_>>()?;
        (ticks.len() == 8).then(|| CpuTimes {
            stolen: ticks[7],
            busy: ticks[0] + ticks[1] + ticks[2] + ticks[5] + ticks[6],
            total: ticks.iter().sum(),
        })
    }

    /// CPU seconds this machine's work took since `earlier`, over all cores.
    pub fn busy_s_since(&self, earlier: &CpuTimes) -> f64 {
        self.busy.saturating_sub(earlier.busy) as f64 / ticks_per_s()
    }

    /// The share of the CPU time since `earlier` that was stolen (0 when none passed).
    pub fn stolen_share_since(&self, earlier: &CpuTimes) -> f64 {
        let total = self.total.saturating_sub(earlier.total);
        if total == 0 { 0.0 } else { self.stolen.saturating_sub(earlier.stolen) as f64 / total as f64 }
    }
}

/// Where `pid` waits in the kernel (`/proc/PID/wchan`), if it waits somewhere.
pub fn wait_channel(pid: u32) -> Option<String> {
    let wchan = std::fs::read_to_string(format!("/proc/{pid}/wchan")).ok()?;
    (!wchan.is_empty() && wchan != "0").then_some(wchan)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_with_memory_cpu_time_and_descriptors() {
        // Enough work for the kernel's CPU clock (10 ms ticks) to count some.
        let start = std::time::Instant::now();
        let mut busy = 0u64;
        while start.elapsed() < std::time::Duration::from_millis(50) {
            busy = busy.wrapping_add(std::hint::black_box(busy) % 7 + 1);
        }
        let me = sample(std::process::id()).expect("this process exists");
        // The main thread's state: it waits for the test threads.
        assert!(matches!(me.state, ProcState::Running | ProcState::Sleeping), "{:?} {busy}", me.state);
        assert!(me.rss_kb > 100, "{me:?}");
        assert!(me.fds >= 3, "{me:?}");
        assert!(me.cpu_s > 0.0, "{me:?}");
    }

    #[test]
    fn the_machine_s_cpu_time_grows_with_work_and_its_stolen_share_is_a_fraction() {
        let before = CpuTimes::now().expect("/proc/stat is readable");
        let start = std::time::Instant::now();
        let mut busy = 0u64;
        while start.elapsed() < std::time::Duration::from_millis(50) {
            busy = busy.wrapping_add(std::hint::black_box(busy) % 7 + 1);
        }
        let after = CpuTimes::now().expect("/proc/stat is readable");
        assert!(after.total > before.total, "{before:?} {after:?} {busy}");
        // 50 ms of this loop are about 5 of the kernel's 10 ms ticks of busy time (less what was
        // stolen), and no core can count more ticks than passed, give or take one at each end.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        let busy_s = after.busy_s_since(&before);
        assert!(busy_s > 0.0 && busy_s <= (start.elapsed().as_secs_f64() + 0.02) * cores, "{busy_s}");
        let share = after.stolen_share_since(&before);
        assert!((0.0..=1.0).contains(&share), "{share}");
        assert_eq!(before.stolen_share_since(&before), 0.0);
    }

    #[test]
    fn a_process_that_is_gone_reads_as_none() {
        let mut child = std::process::Command::new("true").spawn().expect("true runs");
        let pid = child.id();
        child.wait().expect("it ends");
        assert_eq!(sample(pid), None);
    }
}
