//! `octotwin-twin`: the plant twin node (see the crate docs).

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};
use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::{Clock, TwinNode};
use octotwin_core::session::{ZenohArgs, init_logging};
use octotwin_core::{Component, JOINTS, Robot};
use octotwin_twin::node;
use octotwin_twin::plant::PlantConfig;
use octotwin_twin::sim::{Sim, SimConfig};

/// Plant twin of the octotwin dual-arm robot.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    realtime_args: octotwin_core::realtime::RealtimeArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long, global = true)]
    robot: Option<PathBuf>,
    /// Step on the wall clock instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Control period, s.
    #[arg(long, default_value_t = octotwin_core::CONTROL_PERIOD)]
    period: f64,
    /// Integration substep, s.
    #[arg(long, default_value_t = PlantConfig::default().substep)]
    substep: f64,
    /// Real time: command watchdog, in control periods.
    #[arg(long, default_value_t = 5)]
    watchdog: u64,
    /// Real time, paced (for twins on shared hosts): never integrate a period before its
    /// command has come, so a stall of the host stretches simulated time instead of
    /// stopping the run; the watchdog is then `--pace-timeout`.
    #[arg(long, requires = "realtime")]
    pace: bool,
    /// Paced: protective stop after this long without a command, s.
    #[arg(long, default_value_t = TwinNode::default().paced_timeout.as_secs_f64(), requires = "pace")]
    pace_timeout: f64,
    /// Turn on measurement noise with this seed (same seed, same run).
    #[arg(long)]
    noise_seed: Option<u64>,
    /// Initial payload at the left and right TCP, kg.
    #[arg(long, num_args = 2, value_names = ["LEFT", "RIGHT"], default_values_t = [0.0, 0.0])]
    payload: Vec<f64>,
    /// A plant that differs from its description: scales, unknown payload, noise and drive
    /// delay from this TOML file (see the `perturb` module docs).
    #[arg(long)]
    perturb: Option<PathBuf>,
    /// Exit after this many control periods.
    #[arg(long)]
    steps: Option<u64>,
    /// Fault injection (tests of lossy links): drop this fraction of arriving commands.
    #[arg(long, default_value_t = 0.0, value_parser = fraction)]
    drop_commands: f64,
    /// Seed of the injected command loss.
    #[arg(long, default_value_t = 0)]
    drop_seed: u64,
    /// Fault injection (tests of the shadow twin): `KIND:TARGET:AT:VALUE`, striking `AT` s
    /// into every run (torque, payload, friction, encoder, kt; see the `fault` module docs).
    #[arg(long = "fault", value_name = "SPEC")]
    faults: Vec<octotwin_twin::fault::Fault>,
    /// Run as a shadow twin: follow the cell's states and commands, publish residuals and
    /// alarms, never command anything (`--payload` is the payload known until a plan says).
    #[arg(long, conflicts_with_all = ["realtime", "perturb", "faults", "noise_seed", "steps"])]
    shadow: bool,
    /// With `--shadow`: replay this MCAP bag (the viewer's `--save-mcap`, or a robot's
    /// `/joint_states` with `/octotwin/setpoint`) as fast as it computes, printing each alarm
    /// as its JSON and a summary, instead of following a cell.
    #[arg(long, requires = "shadow")]
    replay: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// JSON lines on stdin → mass matrix, gravity, inverse dynamics on stdout.
    Model,
    /// Time the physics (median of 50 batches) and print JSON: ns per forward dynamics,
    /// per substep, per control period, and MuJoCo's step of the same robot.
    Bench,
}

/// A number in [0, 1].
fn fraction(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        _ => Err(format!("{text} is not a fraction in [0, 1]")),
    }
}

fn main() -> anyhow::Result<()> {
    let _log = init_logging();
    let cli = Cli::parse();
    let robot = Robot::load_or_reference(cli.robot.as_deref())?;
    if let Some(Command::Bench) = cli.command {
        let figures = octotwin_twin::bench::time_physics(&robot, cli.robot.as_deref());
        println!("{}", serde_json::to_string(&figures)?);
        return Ok(());
    }
    if let Some(Command::Model) = cli.command {
        let model = RobotModel::new(&robot);
        return octotwin_twin::model::filter(
            &model,
            std::io::stdin().lock(),
            std::io::stdout().lock(),
        );
    }
    if cli.shadow {
        let mut shadow = octotwin_twin::shadow::Shadow::new(
            &robot,
            octotwin_twin::shadow::ShadowConfig::default(),
            cli.period,
        )?;
        let payload = [cli.payload[0], cli.payload[1]];
        octotwin_core::msg::check_payload(&payload).map_err(anyhow::Error::msg)?;
        shadow.set_payload(payload);
        if let Some(bag) = &cli.replay {
            return replay(bag, &robot, shadow, cli.period);
        }
        let keys = cli.zenoh.keys()?;
        let measures = cli.realtime_args.apply(false)?;
        let session = cli.zenoh.open(Component::Shadow)?;
        measures.enter_loop()?;
        let result = octotwin_twin::shadow::node::run(&session, &keys, &robot, shadow);
        let _ = zenoh::Wait::wait(session.close());
        return result;
    }
    let payload = [cli.payload[0], cli.payload[1]];
    let sim_config = SimConfig {
        period: cli.period,
        plant: PlantConfig {
            substep: cli.substep,
            ..PlantConfig::default()
        },
        noise_seed: cli.noise_seed,
        initial_q: [0.0; JOINTS],
        payload,
    };
    let perturbation = match &cli.perturb {
        Some(path) => octotwin_twin::perturb::Perturbation::load(path)?,
        None => octotwin_twin::perturb::Perturbation::default(),
    };
    if !perturbation.is_identity() {
        tracing::info!(?perturbation, "plant perturbed from its description");
    }
    let sim = Sim::perturbed(&robot, &sim_config, &perturbation)?.with_faults(&cli.faults);
    let keys = cli.zenoh.keys()?;
    let realtime = cli.realtime_args.apply(cli.realtime)?;
    let node_config = TwinNode {
        clock: if cli.realtime {
            Clock::Realtime
        } else {
            Clock::Lockstep
        },
        watchdog_periods: cli.watchdog,
        paced: cli.pace,
        paced_timeout: Duration::try_from_secs_f64(cli.pace_timeout)
            .map_err(|e| anyhow::anyhow!("--pace-timeout {}: {e}", cli.pace_timeout))?,
        max_steps: cli.steps,
        drop_commands: cli.drop_commands,
        drop_seed: cli.drop_seed,
        spin: if realtime.fifo_priority.is_some() {
            Duration::ZERO
        } else {
            TwinNode::default().spin
        },
        realtime,
        ..TwinNode::default()
    };
    let session = cli.zenoh.open(Component::Twin)?;
    node_config.realtime.enter_loop()?;
    let result = node::run(&session, &keys, &robot, sim, &node_config);
    let _ = zenoh::Wait::wait(session.close());
    result.map(|_| ())
}

/// `--shadow --replay`: the bag through the shadow, alarms printed as they come, then the
/// replay's counts and speed.
fn replay(
    bag: &std::path::Path,
    robot: &Robot,
    shadow: octotwin_twin::shadow::Shadow,
    period: f64,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let stats = octotwin_twin::shadow::replay::replay(bag, robot, shadow, period, |out| {
        out.alarms
            .iter()
            .for_each(octotwin_twin::shadow::replay::print_alarm)
    })?;
    let elapsed = started.elapsed().as_secs_f64();
    if let Some(why) = &stats.truncated {
        tracing::warn!("{} ends early: {why}", bag.display());
    }
    eprintln!(
        "replayed {} states ({} with their command, {} bad messages left out, {} alarms) of \
         {:.3} s in {elapsed:.3} s",
        stats.states, stats.commands, stats.bad_messages, stats.alarms, stats.duration
    );
    Ok(())
}
