//! Child processes: finding the component binaries and stopping them with their parent.

use std::path::PathBuf;
use std::process::Child;

/// Path of a binary built in the same target directory as the running executable (the
/// launcher's siblings, or for a test in `target/<profile>/deps` the binaries one level up).
pub fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let file = format!("{name}{}", std::env::consts::EXE_SUFFIX);
    let mut dir = exe.parent();
    while let Some(d) = dir {
        let candidate = d.join(&file);
        if candidate.is_file() {
            return Ok(candidate);
        }
        if d.file_name().is_some_and(|n| n != "deps") {
            break;
        }
        dir = d.parent();
    }
    anyhow::bail!(
        "binary `{file}` not found next to {}; build it with `cargo build --workspace`",
        exe.display()
    )
}

/// Runs the calling thread, and every thread it starts from then on, under the SCHED_FIFO
/// real-time policy at `priority` (1 = lowest … 99): twin and controller call it before
/// their Zenoh session opens, so that Zenoh's threads inherit it. Needs CAP_SYS_NICE (root,
/// or `setcap cap_sys_nice+ep` on the binary) or an RLIMIT_RTPRIO of at least `priority`;
/// a cgroup without real-time bandwidth refuses it even to root. The kernel still leaves 5 %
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
    tracing::info!(priority, "running under SCHED_FIFO");
    Ok(())
}

/// The real-time flag of the twin and controller.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct RealtimeArgs {
    /// Run under the SCHED_FIFO real-time policy at this priority, 1–99, the loop and Zenoh's
    /// threads (Linux; needs CAP_SYS_NICE): for real time on a shared host.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
}

impl RealtimeArgs {
    /// Applies the priority, if one was given; call it before the Zenoh session opens.
    pub fn apply(&self) -> anyhow::Result<()> {
        self.rt_priority.map_or(Ok(()), set_realtime_priority)
    }
}

/// Real-time scheduling is implemented for Linux only.
#[cfg(not(target_os = "linux"))]
pub fn set_realtime_priority(priority: u8) -> anyhow::Result<()> {
    anyhow::bail!("real-time priority {priority}: only on Linux")
}

/// A child process that is killed and reaped when dropped.
#[derive(Debug)]
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// The child's process id.
    pub fn id(&self) -> u32 {
        self.0.id()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago (for explicit loopback endpoints of
/// processes that must not meet others, e.g. in tests).
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Component processes started on one host on private loopback ports.
#[derive(Debug)]
pub struct LocalCell {
    /// The processes, killed when this is dropped.
    pub children: Vec<ChildGuard>,
    /// The endpoint each one listens on, in start order.
    pub endpoints: Vec<String>,
}

/// What the children of [`spawn_local`] log, on the launcher's stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChildLog {
    /// As configured by `RUST_LOG` (default: info).
    Inherit,
    /// Warnings and errors only, unless `RUST_LOG` says otherwise (the demo's default, so
    /// its own output stays readable).
    Warnings,
    /// Nothing: stderr discarded.
    Silent,
}

impl ChildLog {
    /// Applies this choice to a child's command.
    pub fn apply(self, cmd: &mut std::process::Command) {
        match self {
            ChildLog::Inherit => {}
            ChildLog::Warnings if std::env::var_os("RUST_LOG").is_none() => {
                cmd.env("RUST_LOG", "warn");
            }
            ChildLog::Warnings => {}
            ChildLog::Silent => {
                cmd.stderr(std::process::Stdio::null());
            }
        }
    }
}

/// Starts `components` (binary name, extra arguments) of cell `cell` in directory `dir`,
/// each listening on a fresh loopback port and connected to the ones started before it, so
/// that the group never meets other processes on the host; `log` says what they log.
pub fn spawn_local(
    cell: &str,
    components: &[(&str, Vec<String>)],
    dir: &std::path::Path,
    log: ChildLog,
) -> anyhow::Result<LocalCell> {
    let mut local = LocalCell {
        children: Vec::new(),
        endpoints: Vec::new(),
    };
    for (binary, extra) in components {
        let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port()?);
        let mut cmd = std::process::Command::new(sibling_binary(binary)?);
        cmd.args(["--cell", cell, "-l", &endpoint]);
        for e in &local.endpoints {
            cmd.args(["-e", e]);
        }
        cmd.args(extra)
            .current_dir(dir)
            .stdin(std::process::Stdio::null());
        log.apply(&mut cmd);
        local.children.push(ChildGuard(cmd.spawn()?));
        local.endpoints.push(endpoint);
    }
    Ok(local)
}
