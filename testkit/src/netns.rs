//! Hosts on one machine: each "host" a Linux network namespace with its own interface and
//! address, all joined by veth links to a bridge in one more namespace (the factory
//! switch). Needs root and iproute2; [`available`] says whether this machine can.

use std::os::fd::AsRawFd;
use std::process::Command;

/// Whether network namespaces joined by veth links to a bridge can be made here, or why
/// not (tests say SKIPPED with it).
pub fn available() -> Result<(), String> {
    let probe = format!("octoprobe{}", std::process::id());
    let veth = format!("vp{}", std::process::id() % 100_000);
    let try_ip = |args: &[&str]| match Command::new("ip").args(args).output() {
        Ok(out) if out.status.success() => Ok(()),
        Ok(out) => Err(String::from_utf8_lossy(&out.stderr).trim().to_string()),
        Err(e) => Err(format!("no `ip` command: {e}")),
    };
    let made = try_ip(&["netns", "add", &probe]).and_then(|()| {
        try_ip(&["-n", &probe, "link", "add", "br0", "type", "bridge"])?;
        try_ip(&[
            "link", "add", &veth, "type", "veth", "peer", "name", "eth0", "netns", &probe,
        ])
    });
    let _ = Command::new("ip").args(["link", "del", &veth]).output();
    let _ = Command::new("ip").args(["netns", "del", &probe]).output();
    made
}

/// One subnet `10.77.<tag>.0/24` of hosts on a bridge; every namespace is deleted on drop.
pub struct Lan {
    tag: u8,
    hosts: Vec<String>,
}

/// Runs `ip ARGS`; fails the test with its message if it fails.
fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip runs");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

impl Lan {
    /// Hosts `hosts` (short names: they go into interface names of at most 15 bytes) on
    /// subnet `tag`, host `i` at address `10.77.<tag>.<i + 1>`.
    pub fn new(tag: u8, hosts: &[&str]) -> Lan {
        let lan = Lan {
            tag,
            hosts: hosts.iter().map(|h| h.to_string()).collect(),
        };
        lan.remove(); // what a killed earlier run left
        let sw = lan.namespace("sw");
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for host in hosts {
            let (ns, veth) = (lan.namespace(host), lan.veth(host));
            ip(&["netns", "add", &ns]);
            ip(&[
                "link", "add", &veth, "type", "veth", "peer", "name", "eth0", "netns", &ns,
            ]);
            ip(&["link", "set", &veth, "netns", &sw]);
            ip(&["-n", &sw, "link", "set", &veth, "master", "br0", "up"]);
            let addr = format!("{}/24", lan.address(host));
            ip(&["-n", &ns, "addr", "add", &addr, "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
        }
        lan
    }

    fn namespace(&self, host: &str) -> String {
        format!("octo{}-{host}", self.tag)
    }

    fn veth(&self, host: &str) -> String {
        format!("v{}{host}", self.tag)
    }

    fn index(&self, host: &str) -> usize {
        self.hosts
            .iter()
            .position(|h| h == host)
            .unwrap_or_else(|| panic!("no host {host} on this LAN"))
    }

    /// `host`'s address.
    pub fn address(&self, host: &str) -> String {
        format!("10.77.{}.{}", self.tag, self.index(host) + 1)
    }

    /// `program` to be run on `host` (`ip netns exec`, which execs it: the child is the
    /// program itself).
    pub fn command(&self, host: &str, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.namespace(host)])
            .arg(program);
        cmd
    }

    /// Moves the calling thread onto `host`: its sockets from now on, and the threads and
    /// processes it starts, are that host's (a test that enters before it first touches
    /// Zenoh has Zenoh's runtime threads there too).
    pub fn enter(&self, host: &str) {
        let path = format!("/var/run/netns/{}", self.namespace(host));
        let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        // SAFETY: setns(2) on a namespace file descriptor that stays open for the call; it
        // changes only the calling thread's network namespace.
        let rc = unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) };
        assert_eq!(rc, 0, "setns {path}: {}", std::io::Error::last_os_error());
    }

    fn remove(&self) {
        for host in self.hosts.iter().map(String::as_str).chain(["sw"]) {
            let _ = Command::new("ip")
                .args(["netns", "del", &self.namespace(host)])
                .output();
            let _ = Command::new("ip")
                .args(["link", "del", &self.veth(host)])
                .output();
        }
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        self.remove();
    }
}
