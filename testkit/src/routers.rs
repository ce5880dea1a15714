//! Plant networks behind routers, from `deploy/routers/`: the router's configuration for a
//! network's own cells, the credentials of every role, the client configuration of a role.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use octotwin_core::msg::JointCommand;
use octotwin_core::{JOINTS, Keys, Message};
use serde_json::{Value, json};
use zenoh::{Session, Wait};

use crate::repo_path;

/// A step no real command carries: the mark of [`forged_command`].
pub const FORGED_STEP: u64 = u64::MAX - 7;

/// The example's cells in `deploy/routers/router.json5`, whose rules, subjects and policies
/// [`router_config`] replaces with a network's own.
const EXAMPLE_CELLS: [&str; 3] = ["cella", "cellb", "cella-ros2"];

/// Roles of every network: the services and the routers' mesh.
pub const SERVICE_ROLES: [&str; 4] = ["fleet", "optimizer", "worker", "router"];

/// The password of `role` in the test's credentials.
fn password(role: &str) -> String {
    format!("{role}-secret")
}

/// Writes `dir/credentials.txt` with a `user:password` line per role: each cell's twin and
/// controller, and [`SERVICE_ROLES`].
pub fn credentials(dir: &Path, cells: &[String]) {
    let roles = cells
        .iter()
        .flat_map(|c| [format!("{c}-twin"), format!("{c}-controller")])
        .chain(SERVICE_ROLES.map(String::from));
    let text: String = roles.map(|r| format!("{r}:{}\n", password(&r))).collect();
    std::fs::write(dir.join("credentials.txt"), text).expect("credentials.txt");
}

/// `deploy/routers/router.json5` for a network holding `cells` (none: the central network),
/// written to `dir/router.json5`: the example's cell rules replaced by one rule, subject and
/// policy per cell (its twin and controller may send anything in its own key space), the
/// rest (services, mesh, forwarding) as the file has it.
pub fn router_config(dir: &Path, cells: &[String]) -> PathBuf {
    let text = std::fs::read_to_string(repo_path("deploy/routers/router.json5")).unwrap();
    let mut config: Value = json5::from_str(&text).expect("router.json5 parses");
    let acl = &mut config["access_control"];
    // An example cell's item (rule, subject), or its name (in a policy).
    let example = |v: &Value| {
        let name = v.as_str().or_else(|| v["id"].as_str());
        EXAMPLE_CELLS.contains(&name.unwrap_or_default())
    };
    let cell_rule = acl["rules"]
        .as_array()
        .and_then(|rules| rules.iter().find(|r| r["id"] == "cella"))
        .cloned()
        .expect("router.json5 has the example cell's rule");
    let list = |acl: &mut Value, key: &str| -> Vec<Value> {
        let items = acl[key].as_array().cloned().unwrap_or_default();
        items.into_iter().filter(|v| !example(v)).collect()
    };
    let mut rules = list(acl, "rules");
    let mut subjects = list(acl, "subjects");
    let mut policies: Vec<Value> = acl["policies"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .into_iter()
        .filter(|p| {
            !p["subjects"]
                .as_array()
                .is_some_and(|s| s.iter().any(example))
        })
        .collect();
    for cell in cells {
        let mut rule = cell_rule.clone();
        rule["id"] = json!(cell);
        rule["key_exprs"] = json!([format!("octotwin/{cell}/**")]);
        rules.push(rule);
        subjects.push(json!({ "id": cell, "usernames": [format!("{cell}-twin"), format!("{cell}-controller")] }));
        policies.push(json!({ "rules": [cell], "subjects": [cell] }));
    }
    (acl["rules"], acl["subjects"], acl["policies"]) =
        (json!(rules), json!(subjects), json!(policies));
    let file = dir.join("router.json5");
    std::fs::write(&file, config.to_string()).expect("router config");
    file
}

/// `deploy/routers/client.json5` for `role`, connecting to `endpoint`, written to
/// `dir/<role>.json5`.
pub fn client_config(dir: &Path, endpoint: &str, role: &str) -> PathBuf {
    let template = std::fs::read_to_string(repo_path("deploy/routers/client.json5"))
        .unwrap()
        .replace("tcp/ROUTER:7447", endpoint)
        .replace("\"cella-controller\"", &format!("\"{role}\""))
        .replace(
            "\"cella-controller-secret\"",
            &format!("\"{}\"", password(role)),
        );
    let file = dir.join(format!("{role}.json5"));
    std::fs::write(&file, template).expect("client config");
    file
}

/// A command for [`FORGED_STEP`] with the drives off: what an intruder would put on a
/// twin's command key.
pub fn forged_command() -> Vec<u8> {
    JointCommand {
        schema: JointCommand::VERSION,
        step: FORGED_STEP,
        current: [0.0; JOINTS],
        enable: false,
    }
    .encode()
}

/// Steps of the commands `watcher` sees on `keys`' command key within 2 s after `put` has
/// run (its subscription given 2 s to reach the routers first).
pub fn commands_seen(watcher: &Session, keys: &Keys, put: impl FnOnce()) -> Vec<u64> {
    let (tx, rx) = mpsc::channel();
    let _sub = watcher
        .declare_subscriber(keys.command())
        .callback(move |s| {
            if let Ok(c) = JointCommand::decode(&s.payload().to_bytes()) {
                let _ = tx.send(c.step);
            }
        })
        .wait()
        .expect("command subscriber");
    std::thread::sleep(Duration::from_secs(2));
    put();
    std::thread::sleep(Duration::from_secs(2));
    rx.try_iter().collect()
}
