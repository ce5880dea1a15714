//! Real-time measures of the twin and controller: the SCHED_FIFO policy, locked and
//! pre-faulted memory, CPU affinity. In real-time mode they are taken by default where the
//! host permits them; each one the host refuses is named at start-up with what it costs, and
//! reported in the component's `info` ([`RealtimeMeasures`]).
//!
//! Each measure is applied to the calling thread before the Zenoh session opens, so the
//! threads Zenoh starts afterwards inherit the policy (at `--zenoh-priority`, by default the
//! loop's) and the affinity, and their stacks are locked as they are mapped (`MCL_FUTURE`);
//! once the session is open, [`RealtimeMeasures::enter_loop`] raises the loop thread to its
//! own priority. Why each measure and what it buys on a loaded host: `docs/realtime.md`.

pub use crate::msg::RealtimeMeasures;

/// SCHED_FIFO priority taken in real-time mode when `--rt-priority` is not given: just below
/// the 50 at which a PREEMPT_RT kernel runs its interrupt threads, so the loop never delays
/// the network interrupts that bring it its messages.
pub const DEFAULT_RT_PRIORITY: u8 = 49;

/// Bytes of the loop thread's stack touched at start, so that its first deep call does not
/// page-fault in the middle of a period.
const STACK_PREFAULT: usize = 256 * 1024;

/// What a refused measure costs, as stated at start-up (figures: `docs/realtime.md`).
const FIFO_COST: &str = "periods are scheduled like any other task: under load, deadline misses \
     and watchdog stops rise by orders of magnitude";
const MLOCK_COST: &str =
    "a page fault (first touch, or memory reclaimed under pressure) can stall a period";

/// The real-time flags of the twin and controller.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct RealtimeArgs {
    /// SCHED_FIFO priority, 1–99, of the loop and (unless `--zenoh-priority`) Zenoh's
    /// threads. Real-time mode takes it by default (priority 49) where the host permits;
    /// given explicitly it applies in any mode and a refusal is an error. Needs CAP_SYS_NICE
    /// or an RLIMIT_RTPRIO.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Pin the process (loop and Zenoh's threads) to these CPUs, e.g. `--cpu 1`: on a host
    /// with a core to spare for the cell.
    #[arg(long, value_delimiter = ',', value_name = "CPUS")]
    pub cpu: Vec<usize>,
    /// Take no real-time measures (default scheduler, memory not locked), also in
    /// real-time mode: for comparison, or on a host shared with more important work.
    #[arg(long, conflicts_with_all = ["rt_priority", "zenoh_priority", "cpu"])]
    pub no_rt_measures: bool,
    /// SCHED_FIFO priority of Zenoh's threads (default: the loop's) where SCHED_FIFO is
    /// taken. Below the loop's, the loop preempts its session's network work; the soak
    /// measured no gain on a 2-core host (`docs/realtime.md`).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub zenoh_priority: Option<u8>,
}

impl RealtimeArgs {
    /// Takes the measures asked for (`realtime`: the component runs on the wall clock, so
    /// the defaults apply); call it on the thread that runs the loop, before the Zenoh
    /// session opens. Fails only where the user asked explicitly for a measure the host
    /// refuses (`--rt-priority`, `--cpu`); a refused default is logged and reported.
    pub fn apply(&self, realtime: bool) -> anyhow::Result<RealtimeMeasures> {
        let mut taken = RealtimeMeasures::default();
        if self.no_rt_measures {
            if realtime {
                tracing::warn!("real-time measures off (--no-rt-measures): {FIFO_COST}");
            }
            return Ok(taken);
        }
        if !self.cpu.is_empty() {
            set_affinity(&self.cpu)?;
            taken.cpus = allowed_cpus(); // in effect: the asked ones the host has
        }
        // The thread leaves here at Zenoh's priority, which its threads inherit; `enter_loop`
        // takes the loop's once the session is open. The loop's is tried first, so raising
        // back to it cannot be refused.
        let zenoh = |p: u8| self.zenoh_priority.unwrap_or(p);
        let wanted = self.rt_priority.or(realtime.then_some(DEFAULT_RT_PRIORITY));
        if let Some(p) = wanted {
            match set_realtime_priority(p).and_then(|()| set_realtime_priority(zenoh(p))) {
                Ok(()) => (taken.fifo_priority, taken.zenoh_priority) = (Some(p), Some(zenoh(p))),
                Err(e) if self.rt_priority.is_some() => return Err(e),
                Err(e) => taken.refuse(format!("SCHED_FIFO refused ({e}): {FIFO_COST}")),
            }
        }
        if realtime {
            match lock_memory() {
                Ok(()) => taken.memory_locked = true,
                Err(e) => taken.refuse(format!("memory not locked ({e}): {MLOCK_COST}")),
            }
            prefault_stack();
        }
        if realtime || taken.fifo_priority.is_some() {
            tracing::info!(?taken, "real-time measures");
        }
        Ok(taken)
    }
}

impl RealtimeMeasures {
    /// Puts the calling thread, the loop's, at the loop's priority; call it once the Zenoh
    /// session is open (its threads keep the priority they were started with).
    pub fn enter_loop(&self) -> anyhow::Result<()> {
        match self.fifo_priority {
            Some(p) if self.zenoh_priority != Some(p) => set_realtime_priority(p),
            _ => Ok(()),
        }
    }

    fn refuse(&mut self, why: String) {
        tracing::warn!("real-time measure not taken: {why}");
        self.refused.push(why);
    }
}

/// Runs the calling thread, and every thread it starts from then on, under the SCHED_FIFO
/// real-time policy at `priority` (1 = lowest … 99). Needs CAP_SYS_NICE (root, or
/// `setcap cap_sys_nice+ep` on the binary) or an RLIMIT_RTPRIO of at least `priority`; a
/// cgroup without real-time bandwidth refuses it even to root. The kernel still leaves 5 %
/// of every second to other tasks (`/proc/sys/kernel/sched_rt_runtime_us`). (glibc: the
/// call is the Linux syscall, which acts on the calling thread.)
#[cfg(target_os = "linux")]
pub fn set_realtime_priority(priority: u8) -> anyhow::Result<()> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a valid sched_param that the call only reads; pid 0 means the
    // calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        anyhow::bail!(
            "real-time priority {priority} (SCHED_FIFO): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Real-time scheduling is implemented for Linux only.
#[cfg(not(target_os = "linux"))]
pub fn set_realtime_priority(priority: u8) -> anyhow::Result<()> {
    anyhow::bail!("real-time priority {priority}: only on Linux")
}

/// Puts the calling thread back under the normal policy (SCHED_OTHER): for a helper thread
/// of a real-time process (file writing, logging) that must not compete with its loop. A
/// refusal is logged; the thread then keeps its policy.
pub fn leave_realtime() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: as in `set_realtime_priority`; priority 0 is the only one of SCHED_OTHER.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
            tracing::warn!("leaving SCHED_FIFO: {}", std::io::Error::last_os_error());
        }
    }
}

/// CPU time the calling thread has run so far (`CLOCK_THREAD_CPUTIME_ID`). On a guest
/// kernel with paravirtual steal accounting (`CONFIG_PARAVIRT_TIME_ACCOUNTING`) time the
/// hypervisor took the CPU away is not counted, so wall time minus this time over a stretch
/// of work is the time the thread was not running.
#[cfg(target_os = "linux")]
fn thread_cpu_time() -> std::time::Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec the call writes.
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } != 0 {
        return std::time::Duration::ZERO;
    }
    std::time::Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Per-thread CPU time is read on Linux only.
#[cfg(not(target_os = "linux"))]
fn thread_cpu_time() -> std::time::Duration {
    std::time::Duration::ZERO
}

/// An instant of a thread's life: wall clock, CPU time run, context switches.
#[derive(Clone, Copy, Debug)]
pub struct ThreadMark {
    at: std::time::Instant,
    cpu: std::time::Duration,
    switches: (u64, u64),
}

/// What a thread did between two [`ThreadMark`]s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ThreadSpan {
    /// Wall time.
    pub wall: std::time::Duration,
    /// CPU time the thread ran (`CLOCK_THREAD_CPUTIME_ID`: without time the hypervisor
    /// took, on a kernel with paravirtual steal accounting).
    pub cpu: std::time::Duration,
    /// Times it blocked (voluntary context switches).
    pub blocked: u64,
    /// Times it was preempted (involuntary context switches).
    pub preempted: u64,
}

impl ThreadMark {
    /// The calling thread, now.
    pub fn now() -> ThreadMark {
        ThreadMark {
            at: std::time::Instant::now(),
            cpu: thread_cpu_time(),
            switches: thread_switches(),
        }
    }

    /// The wall-clock instant of the mark.
    pub fn at(&self) -> std::time::Instant {
        self.at
    }

    /// What the thread did from `earlier` to this mark (zero where a counter went back).
    pub fn since(&self, earlier: &ThreadMark) -> ThreadSpan {
        ThreadSpan {
            wall: self.at.saturating_duration_since(earlier.at),
            cpu: self.cpu.saturating_sub(earlier.cpu),
            blocked: self.switches.0.saturating_sub(earlier.switches.0),
            preempted: self.switches.1.saturating_sub(earlier.switches.1),
        }
    }
}

/// Context switches of the calling thread so far: (voluntary — it blocked —, involuntary —
/// it was preempted —), from `getrusage(RUSAGE_THREAD)`.
#[cfg(target_os = "linux")]
fn thread_switches() -> (u64, u64) {
    // SAFETY: an all-zero rusage is valid; the call writes it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is a valid rusage the call writes.
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) } != 0 {
        return (0, 0);
    }
    (usage.ru_nvcsw as u64, usage.ru_nivcsw as u64)
}

/// Per-thread switch counts are read on Linux only.
#[cfg(not(target_os = "linux"))]
fn thread_switches() -> (u64, u64) {
    (0, 0)
}

/// Locks every current and future page of the process in memory (`mlockall`). Only where
/// the lock cannot make a later allocation fail: with CAP_IPC_LOCK or an unlimited
/// RLIMIT_MEMLOCK (with a finite limit, `MCL_FUTURE` turns the limit into an
/// out-of-memory abort of whichever allocation crosses it).
#[cfg(target_os = "linux")]
fn lock_memory() -> anyhow::Result<()> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `limit` is a valid rlimit the call writes.
    let unlimited = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) } == 0
        && limit.rlim_cur == libc::RLIM_INFINITY;
    if !unlimited && !has_capability(CAP_IPC_LOCK) {
        anyhow::bail!(
            "RLIMIT_MEMLOCK is {} KiB and CAP_IPC_LOCK is missing: raise `ulimit -l` to \
             unlimited or grant the capability",
            limit.rlim_cur / 1024
        );
    }
    // SAFETY: plain syscall on the calling process, no pointers.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        anyhow::bail!("mlockall: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(not(target_os = "linux"))]
fn lock_memory() -> anyhow::Result<()> {
    anyhow::bail!("memory locking: only on Linux")
}

/// Bit of CAP_IPC_LOCK in the capability sets (linux/capability.h).
#[cfg(target_os = "linux")]
const CAP_IPC_LOCK: u32 = 14;

/// Whether the process holds capability `bit` in its effective set (`/proc/self/status`).
#[cfg(target_os = "linux")]
fn has_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|status| capability_in(&status, bit))
}

/// Whether the `CapEff:` line of a `/proc/PID/status` text has bit `bit` set.
#[cfg(any(target_os = "linux", test))]
fn capability_in(status: &str, bit: u32) -> bool {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .is_some_and(|caps| caps >> bit & 1 == 1)
}

/// Pins the calling thread (and the threads it starts later) to `cpus`.
#[cfg(target_os = "linux")]
fn set_affinity(cpus: &[usize]) -> anyhow::Result<()> {
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    for &cpu in cpus {
        anyhow::ensure!(
            cpu < max,
            "--cpu {cpu}: above the largest CPU number {}",
            max - 1
        );
        // SAFETY: `cpu` is within the set, checked above.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) };
    if rc != 0 {
        anyhow::bail!("--cpu {cpus:?}: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// The CPUs the calling thread may run on (`sched_getaffinity`); empty where unknown.
#[cfg(target_os = "linux")]
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: an all-zero cpu_set_t is the empty set; the call writes it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 is the calling thread.
    if unsafe { libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set) } != 0 {
        return Vec::new();
    }
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: every index is within the set.
    (0..max)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// The allowed CPUs are read on Linux only.
#[cfg(not(target_os = "linux"))]
pub fn allowed_cpus() -> Vec<usize> {
    Vec::new()
}

#[cfg(not(target_os = "linux"))]
fn set_affinity(cpus: &[usize]) -> anyhow::Result<()> {
    anyhow::bail!("--cpu {cpus:?}: only on Linux")
}

/// Touches [`STACK_PREFAULT`] bytes of the calling thread's stack.
fn prefault_stack() {
    let mut probe = [0u8; STACK_PREFAULT];
    // Volatile writes, one per page, which the optimiser cannot drop.
    for i in (0..STACK_PREFAULT).step_by(4096) {
        // SAFETY: `i` is within `probe`.
        unsafe { std::ptr::write_volatile(probe.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&probe);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_measures_in_lockstep_without_flags() {
        let taken = RealtimeArgs::default().apply(false).unwrap();
        assert_eq!(taken, RealtimeMeasures::default());
    }

    #[test]
    fn an_impossible_cpu_is_an_error() {
        let args = RealtimeArgs {
            cpu: vec![100_000],
            ..RealtimeArgs::default()
        };
        assert!(args.apply(false).is_err());
    }

    #[test]
    fn capabilities_parse_from_a_status_text() {
        let status = "Name:\tx\nCapPrm:\t0000000000000000\nCapEff:\t0000000000004000\n";
        assert!(capability_in(status, 14));
        assert!(!capability_in(status, 13));
        assert!(!capability_in("CapEff:\tzz\n", 14));
        assert!(!capability_in("", 14));
    }

    #[test]
    fn a_thread_span_counts_its_own_work_and_never_goes_negative() {
        let a = ThreadMark::now();
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_add(i * i);
        }
        std::hint::black_box(x);
        let b = ThreadMark::now();
        let span = b.since(&a);
        assert!(span.cpu <= span.wall + std::time::Duration::from_millis(1));
        #[cfg(target_os = "linux")]
        assert!(span.cpu > std::time::Duration::ZERO, "{span:?}");
        assert_eq!(a.since(&b), ThreadSpan::default());
    }
}
