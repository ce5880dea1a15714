//! Child processes: finding the component binaries and stopping them with their parent.

use std::path::PathBuf;
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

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

/// Waits up to `within` for a server to accept TCP connections at `addr` (an unspecified
/// address is tried on loopback). A Zenoh client gives up at once when its router or peer is
/// not listening yet, so whoever starts a server and then its clients waits here between.
pub fn await_listening(addr: std::net::SocketAddr, within: Duration) -> anyhow::Result<()> {
    poll_listening(addr, within, || None)
}

impl ChildGuard {
    /// [`await_listening`] for the server this child runs: fails at once if it exits first.
    pub fn await_listening(
        &mut self,
        addr: std::net::SocketAddr,
        within: Duration,
    ) -> anyhow::Result<()> {
        poll_listening(addr, within, || match self.0.try_wait() {
            Ok(Some(status)) => Some(format!("the server exited ({status})")),
            Ok(None) => None,
            Err(e) => Some(format!("the server's status: {e}")),
        })
    }
}

/// Polls `addr` until it accepts, `within` passes, or `gone` says why the server never will.
fn poll_listening(
    addr: std::net::SocketAddr,
    within: Duration,
    mut gone: impl FnMut() -> Option<String>,
) -> anyhow::Result<()> {
    let mut addr = addr;
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::IpAddr::from([127, 0, 0, 1]));
    }
    let deadline = Instant::now() + within;
    while std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        if let Some(why) = gone() {
            anyhow::bail!("nothing will answer at {addr}: {why}");
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "nothing answers at {addr} after {within:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// Component processes started on one host on private loopback ports, found by the
/// binary each runs.
#[derive(Debug)]
pub struct LocalCell {
    /// The processes with their binaries, in start order; killed when this is dropped.
    children: Vec<(String, ChildGuard)>,
    /// The endpoint each one listens on, in start order.
    pub endpoints: Vec<String>,
}

impl LocalCell {
    /// The process running `binary` (e.g. `octotwin-viewer`), unless it was never started
    /// or has been stopped.
    pub fn child(&mut self, binary: &str) -> Option<&mut Child> {
        self.children
            .iter_mut()
            .find(|(b, _)| b == binary)
            .map(|(_, guard)| &mut guard.0)
    }

    /// Stops the process running `binary` as an operator does (SIGTERM) and waits for it to
    /// exit: its exit status (a component that finishes cleanly exits with success).
    pub fn terminate(&mut self, binary: &str) -> anyhow::Result<ExitStatus> {
        let child = self
            .child(binary)
            .ok_or_else(|| anyhow::anyhow!("no {binary} running"))?;
        let pid = libc::pid_t::try_from(child.id())?;
        // SAFETY: kill(2) on the pid of a child this process has not reaped yet (so it
        // cannot name another process), with a plain signal number.
        if unsafe { libc::kill(pid, libc::SIGTERM) } != 0 {
            anyhow::bail!("SIGTERM to {binary}: {}", std::io::Error::last_os_error());
        }
        Ok(child.wait()?)
    }

    /// Kills the process running `binary` at once (SIGKILL, as a crash would) and forgets
    /// it; false if there is none.
    pub fn stop(&mut self, binary: &str) -> bool {
        let Some(i) = self.children.iter().position(|(b, _)| b == binary) else {
            return false;
        };
        self.children.remove(i); // the guard kills and reaps it
        true
    }

    /// The first process held that has exited, with its binary and exit status.
    pub fn exited(&mut self) -> Option<(&str, ExitStatus)> {
        self.children.iter_mut().find_map(|(binary, guard)| {
            let status = guard.0.try_wait().ok().flatten()?;
            Some((binary.as_str(), status))
        })
    }

    /// Every process still held.
    pub fn processes(&mut self) -> impl Iterator<Item = &mut Child> {
        self.children.iter_mut().map(|(_, guard)| &mut guard.0)
    }
}

/// What the children of [`spawn_local`] log, on the launcher's stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChildLog {
    /// As configured by `RUST_LOG` (default: info).
    Inherit,
    /// Errors only, unless `RUST_LOG` says otherwise (the demo's default, so its own
    /// output is its story).
    Errors,
    /// Nothing: stderr discarded.
    Silent,
}

impl ChildLog {
    /// Applies this choice to a child's command.
    pub fn apply(self, cmd: &mut std::process::Command) {
        match self {
            ChildLog::Inherit => {}
            ChildLog::Errors if std::env::var_os("RUST_LOG").is_none() => {
                cmd.env("RUST_LOG", "error");
            }
            ChildLog::Errors => {}
            ChildLog::Silent => {
                cmd.stderr(std::process::Stdio::null());
            }
        }
    }
}

/// How the processes of a [`spawn_local`] group reach each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LocalLink {
    /// TCP on 127.0.0.1, a fresh port each.
    Tcp,
    /// Unix stream sockets in the group's directory: no IP stack, no deferred network
    /// work (softirqs) between the processes.
    Unix,
}

impl LocalLink {
    /// A fresh endpoint for process `index` of cell `cell` in `dir`.
    pub fn endpoint(
        self,
        cell: &str,
        index: usize,
        dir: &std::path::Path,
    ) -> anyhow::Result<String> {
        Ok(match self {
            LocalLink::Tcp => format!("tcp/127.0.0.1:{}", free_loopback_port()?),
            LocalLink::Unix => {
                let path = std::path::absolute(dir)?.join(format!("{cell}-{index}.sock"));
                let _ = std::fs::remove_file(&path); // a socket left by an earlier run
                format!("unixsock-stream/{}", path.display())
            }
        })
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
    spawn_local_linked(cell, components, dir, log, LocalLink::Tcp)
}

/// [`spawn_local`] with the processes linked by `link`.
pub fn spawn_local_linked(
    cell: &str,
    components: &[(&str, Vec<String>)],
    dir: &std::path::Path,
    log: ChildLog,
    link: LocalLink,
) -> anyhow::Result<LocalCell> {
    let mut local = LocalCell {
        children: Vec::new(),
        endpoints: Vec::new(),
    };
    for (index, (binary, extra)) in components.iter().enumerate() {
        let endpoint = link.endpoint(cell, index, dir)?;
        let mut cmd = std::process::Command::new(sibling_binary(binary)?);
        cmd.args(["--cell", cell, "-l", &endpoint]);
        for e in &local.endpoints {
            cmd.args(["-e", e]);
        }
        cmd.args(extra)
            .current_dir(dir)
            .stdin(std::process::Stdio::null());
        log.apply(&mut cmd);
        local
            .children
            .push((binary.to_string(), ChildGuard(cmd.spawn()?)));
        local.endpoints.push(endpoint);
    }
    Ok(local)
}
