//! The bench's real-time part: B-shape runs back to back on a real-time twin and controller
//! at 1 kHz, with and without the real-time measures, over TCP or unix sockets, and the soak
//! (`--soak SECONDS --load N`): the same beside N busy processes the bench starts.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use octotwin_core::Component;
use octotwin_core::histogram::{LatencyHistogram, Spread, micros};
use octotwin_core::msg::{ControllerInfo, RealtimeMeasures, RunOutcome, TwinInfo, TwinStats};
use octotwin_core::process::{ChildGuard, ChildLog, LocalCell, LocalLink, sibling_binary};
use octotwin_core::tasks::TaskKind;

use super::measure::{Table, info_of, open, run_task};

/// One way of running the real-time cell.
pub struct Setup {
    /// Shown in every row of this setup.
    pub label: String,
    /// Arguments given to both twin and controller.
    pub args: Vec<String>,
    /// Arguments given to the twin only.
    pub twin_args: Vec<String>,
    /// How the two processes are linked.
    pub link: LocalLink,
}

impl Setup {
    fn new(label: &str, args: &[&str], link: LocalLink) -> Setup {
        Setup {
            label: label.into(),
            args: args.iter().map(|a| a.to_string()).collect(),
            twin_args: Vec::new(),
            link,
        }
    }

    /// Whether the twin of this setup is paced.
    fn paced(&self) -> bool {
        self.twin_args.iter().any(|a| a == "--pace")
    }

    /// The bench's two real-time setups: the default scheduler, and the real-time measures
    /// the components take by default.
    pub fn standard() -> Vec<Setup> {
        vec![
            Setup::new("default scheduler", &["--no-rt-measures"], LocalLink::Tcp),
            Setup::new("real-time measures", &[], LocalLink::Tcp),
        ]
    }

    /// The soak's setups: the standard two, the measures with Zenoh's threads one below the
    /// loop's priority, over unix sockets, (on a host with a core to spare) the cell pinned to
    /// the last CPU as well, and that best hard setup with a paced twin.
    pub fn soak() -> Vec<Setup> {
        let mut setups = Setup::standard();
        setups.push(Setup::new(
            "real-time measures, Zenoh's threads one below the loop",
            &["--zenoh-priority", "48"],
            LocalLink::Tcp,
        ));
        setups.push(Setup::new(
            "real-time measures, unix sockets",
            &[],
            LocalLink::Unix,
        ));
        let cpus = octotwin_core::realtime::allowed_cpus();
        if let (true, Some(last)) = (cpus.len() > 1, cpus.last()) {
            let last = last.to_string();
            setups.push(Setup {
                label: format!("real-time measures, unix sockets, --cpu {last}"),
                args: vec!["--cpu".into(), last],
                twin_args: Vec::new(),
                link: LocalLink::Unix,
            });
        }
        let best = setups.last().map(|s| (s.label.clone(), s.args.clone()));
        if let Some((label, args)) = best {
            setups.push(Setup {
                label: format!(
                    "paced twin, {}",
                    label.trim_start_matches("real-time measures, ")
                ),
                args,
                twin_args: vec!["--pace".into()],
                link: LocalLink::Unix,
            });
        }
        setups
    }
}

/// What one real-time measurement produced.
struct Outcome {
    twin: TwinStats,
    controller: ControllerInfo,
    measures: RealtimeMeasures,
    runs: usize,
    completed: usize,
    steal_percent: Option<f64>,
}

/// Runs `setup` for `secs` and adds its rows to `t`; `soak` adds the per-stage rows.
pub(super) fn measure(
    dir: &Path,
    t: &mut Table,
    secs: f64,
    setup: &Setup,
    soak: bool,
) -> anyhow::Result<()> {
    let o = run_for(dir, secs, setup)?;
    let mode = format!(" ({})", setup.label);
    let steps = o.twin.steps as f64;
    let misses = o.twin.deadline_misses as f64;
    t.row(
        &format!("real time 1 kHz, {secs:.0} s: deadline misses{mode}"),
        format!(
            "{misses:.0} of {steps:.0} ({:.3} %)",
            100.0 * misses / steps
        ),
        &format!(
            "goal ≤ 0.1 %; measures taken: {}",
            serde_json::json!(o.measures)
        ),
    );
    t.row(
        &format!("real time state → command latency{mode}"),
        show(o.twin.latency()),
        "goal p99 ≤ 200 µs",
    );
    t.row(
        &format!("real time runs completed (B-shape, back to back){mode}"),
        format!("{} of {}", o.completed, o.runs),
        &format!(
            "{} watchdog stops; a watchdog stop aborts a run",
            o.twin.watchdog_stops
        ),
    );
    t.row(
        &format!("real time period{mode}"),
        show(o.twin.period()),
        "nominal 1000 µs",
    );
    if setup.paced() {
        t.row(
            &format!("paced: real-time factor; stalls absorbed{mode}"),
            format!(
                "{:.4}; {} stalls, {:.1} ms stretched",
                o.twin.realtime_factor,
                o.twin.paced_stalls,
                o.twin.paced_stretch_us / 1e3
            ),
            "goal: every run completed, factor ≥ 0.99",
        );
    }
    if soak {
        stage_rows(t, &o, &mode)?;
    }
    Ok(())
}

/// Where the time of a period went: the twin's stages, the controller's handling, and the
/// time the hypervisor took the CPUs away.
fn stage_rows(t: &mut Table, o: &Outcome, mode: &str) -> anyhow::Result<()> {
    t.row(
        &format!("  twin ready to publish, after its deadline{mode}"),
        show(o.twin.ready_late()),
        "a late wake-up, or a step that overran",
    );
    t.row(
        &format!("  twin step + encode{mode}"),
        show(o.twin.compute()),
        "physics",
    );
    t.row(
        &format!("  twin publication{mode}"),
        show(o.twin.publish()),
        "Zenoh put",
    );
    t.row(
        &format!("  twin work over 1 ms (step + publication){mode}"),
        format!(
            "{} periods, {:.1} ms wall",
            o.twin.busy_stalls,
            o.twin.busy_stall_wall_us / 1e3
        ),
        &format!(
            "of which the loop thread ran {:.1} ms (CPU time without stolen time); it \
             blocked {} and was preempted {} times",
            o.twin.busy_stall_cpu_us / 1e3,
            o.twin.busy_stall_blocked,
            o.twin.busy_stall_preempted
        ),
    );
    t.row(
        &format!("  controller: state arrival → command sent{mode}"),
        show(o.controller.handling),
        "controller loop",
    );
    t.row(
        &format!("  CPU time stolen by the hypervisor{mode}"),
        o.steal_percent
            .map_or("not measured".into(), |s| format!("{s:.2} %")),
        "/proc/stat steal, all CPUs",
    );
    Ok(())
}

/// B-shape runs back to back for `secs` on a real-time cell set up as `setup`.
fn run_for(dir: &Path, secs: f64, setup: &Setup) -> anyhow::Result<Outcome> {
    static CELLS: AtomicUsize = AtomicUsize::new(0);
    let cell = format!(
        "benchrt{}x{}",
        std::process::id(),
        CELLS.fetch_add(1, Ordering::Relaxed)
    );
    let mut local = realtime_cell(dir, &cell, setup)?;
    // A component that may not take an explicitly asked measure exits at once.
    std::thread::sleep(Duration::from_millis(500));
    for child in local.processes() {
        if let Some(status) = child.try_wait()? {
            anyhow::bail!("a real-time component exited at start ({status})");
        }
    }
    let (session, keys) = open(&cell, &local)?;
    let stolen = steal_ticks();
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let (mut runs, mut completed) = (0, 0);
    while Instant::now() < until {
        let record = run_task(&session, &keys, TaskKind::BShape, 10 + runs as u64)?;
        completed += usize::from(record.outcome == RunOutcome::Completed);
        runs += 1;
    }
    let steal_percent = match (stolen, steal_ticks()) {
        (Some((s0, t0)), Some((s1, t1))) if t1 > t0 && s1 >= s0 => {
            Some(100.0 * (s1 - s0) as f64 / (t1 - t0) as f64)
        }
        _ => None,
    };
    let twin: TwinInfo = info_of(&session, &keys, Component::Twin)?;
    let controller = info_of(&session, &keys, Component::Controller)?;
    Ok(Outcome {
        measures: twin.node.realtime,
        twin: twin.stats,
        controller,
        runs,
        completed,
        steal_percent,
    })
}

/// A real-time twin and a controller of `setup`, silent.
fn realtime_cell(dir: &Path, cell: &str, setup: &Setup) -> anyhow::Result<LocalCell> {
    let twin = [
        vec!["--realtime".to_string()],
        setup.args.clone(),
        setup.twin_args.clone(),
    ]
    .concat();
    let controller = [vec!["--realtime".into()], setup.args.clone()].concat();
    octotwin_core::process::spawn_local_linked(
        cell,
        &[("octotwin-twin", twin), ("octotwin-controller", controller)],
        dir,
        ChildLog::Silent,
        setup.link,
    )
}

/// The soak: every soak setup for `secs` beside `load` busy processes, after a bare timer
/// thread for the same time (what the host itself delivers, without Zenoh or the cell).
pub(super) fn soak(dir: &Path, t: &mut Table, secs: f64, load: usize) -> anyhow::Result<()> {
    let _load = start_load(load)?;
    let probe = std::thread::spawn(move || timer_probe(secs))
        .join()
        .map_err(|_| anyhow::anyhow!("the timer probe panicked"))?;
    let policy = match probe.fifo {
        true => format!(
            "SCHED_FIFO {}",
            octotwin_core::realtime::DEFAULT_RT_PRIORITY
        ),
        false => "default scheduler".into(),
    };
    let mode = format!(" ({policy}, load {load})");
    t.row(
        &format!("bare 1 kHz timer thread, {secs:.0} s: wake-up lateness{mode}"),
        show(probe.lateness.spread()),
        "no Zenoh, no cell: sleep to each deadline, nothing else",
    );
    t.row(
        &format!("bare timer thread: wake-ups over 1 ms late{mode}"),
        format!("{} of {}", probe.stalls, probe.periods),
        &format!(
            "{} of them with CPU time stolen by the hypervisor in the same ≤ 20 ms (base \
             rate: {:.1} % of 10 ms windows)",
            probe.stalls_with_steal,
            100.0 * probe.readings_with_steal as f64 / probe.readings.max(1) as f64
        ),
    );
    for setup in Setup::soak() {
        let setup = Setup {
            label: format!("{}, load {load}", setup.label),
            ..setup
        };
        // A setup the host does not permit (a pinned CPU outside a cpuset) is reported and
        // skipped; the others still run.
        if let Err(e) = measure(dir, t, secs, &setup, true) {
            t.row(
                &format!("real time ({})", setup.label),
                "not measured".into(),
                &format!("{e}"),
            );
        }
    }
    Ok(())
}

/// What the bare timer thread saw.
struct Probe {
    fifo: bool,
    lateness: LatencyHistogram,
    periods: u64,
    stalls: u64,
    stalls_with_steal: u64,
    /// 10 ms readings, and those in which some CPU's steal counter moved (the base rate).
    readings: u64,
    readings_with_steal: u64,
}

/// A thread (under SCHED_FIFO 49 where permitted) that sleeps to each 1 ms deadline for
/// `secs` and records how late it wakes; for each wake-up over 1 ms late it checks whether
/// the host's steal counters moved since the reading before (taken every 10 ms).
fn timer_probe(secs: f64) -> Probe {
    let fifo = octotwin_core::realtime::set_realtime_priority(
        octotwin_core::realtime::DEFAULT_RT_PRIORITY,
    )
    .is_ok();
    let mut probe = Probe {
        fifo,
        lateness: LatencyHistogram::default(),
        periods: 0,
        stalls: 0,
        stalls_with_steal: 0,
        readings: 0,
        readings_with_steal: 0,
    };
    let period = Duration::from_millis(1);
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let mut deadline = Instant::now() + period;
    let mut steal = cpu_steal_ticks();
    while deadline < until {
        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        let late = Instant::now().saturating_duration_since(deadline);
        probe.lateness.record(micros(late));
        probe.periods += 1;
        if late > period || probe.periods.is_multiple_of(10) {
            let now = cpu_steal_ticks();
            let stolen = u64::from(now.iter().zip(&steal).any(|(a, b)| a > b));
            if late > period {
                probe.stalls += 1;
                probe.stalls_with_steal += stolen;
            } else {
                probe.readings += 1;
                probe.readings_with_steal += stolen;
            }
            steal = now;
        }
        deadline = (deadline + period).max(Instant::now());
    }
    probe
}

/// Steal ticks of each CPU so far.
fn cpu_steal_ticks() -> Vec<u64> {
    cpu_ticks()
        .iter()
        .skip(1)
        .map(|(steal, _)| *steal)
        .collect()
}

/// `load` processes of `octotwin load`, killed when the returned guards drop.
fn start_load(load: usize) -> anyhow::Result<Vec<ChildGuard>> {
    (0..load)
        .map(|_| {
            Ok(ChildGuard(
                std::process::Command::new(sibling_binary("octotwin")?)
                    .arg("load")
                    .stdin(std::process::Stdio::null())
                    .stdout(std::process::Stdio::null())
                    .spawn()?,
            ))
        })
        .collect()
}

/// `octotwin load`: keeps one CPU busy until killed, with the memory traffic of a build
/// (a 64 MiB buffer written through, one cache line at a time), not only arithmetic.
pub fn busy() -> ! {
    let mut buffer = vec![0u8; 64 << 20];
    let mut round = 0u8;
    loop {
        round = round.wrapping_add(1);
        for i in (0..buffer.len()).step_by(64) {
            buffer[i] = buffer[i].wrapping_add(round);
        }
        std::hint::black_box(&buffer);
    }
}

/// (steal, total) CPU ticks of the whole host so far.
fn steal_ticks() -> Option<(u64, u64)> {
    cpu_ticks().first().copied()
}

/// (steal, total) ticks of the `cpu` lines of `/proc/stat`: the whole host first, then each
/// CPU (fields: user nice system idle iowait irq softirq steal …); empty where unreadable.
fn cpu_ticks() -> Vec<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    stat.lines()
        .filter(|l| l.starts_with("cpu"))
        .filter_map(|l| {
            let ticks: Vec<u64> = l
                .split_whitespace()
                .skip(1)
                .map(|v| v.parse().ok())
                .collect::<Option<_>>()?;
            Some((*ticks.get(7)?, ticks.iter().take(8).sum()))
        })
        .collect()
}

/// A median, p99 and maximum in µs as the table shows them.
fn show(s: Spread) -> String {
    format!(
        "{:.0} µs (p99 {:.0}, max {:.0})",
        s.p50_us, s.p99_us, s.max_us
    )
}
