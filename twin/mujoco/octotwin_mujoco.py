#!/usr/bin/env python3
"""MuJoCo's model of an octotwin robot directory (octotwin.urdf and drives.toml), for
comparing the twin's physics with MuJoCo's.

The URDF is loaded as it is; the drive table adds what the URDF lacks: each joint's
reflected rotor inertia N²·Jm as MuJoCo's armature, its viscous friction as damping and its
Coulomb friction as frictionloss, and a motor actuator with gear N·Kt (control: armature
current, A). A payload is a point mass at the TCP body (MuJoCo merges it into link 4). The
integrator is MuJoCo's semi-implicit Euler with implicit damping, the twin's scheme, at the
twin's substep.

    octotwin_mujoco.py agree DIR   JSON lines {"q": [8], "qd": [8], "payload": [2]} on stdin
                                   -> {"mass_matrix": [[8] * 8], "bias": [8]} per line
                                   (mj_fullM, qfrc_bias: M·q̈ + C·q̇ + G = τ)
    octotwin_mujoco.py bench DIR   -> one JSON object: ns per mj_step, native rollout and
                                   Python loop, at the twin's bench state

Exits with status 3 and the reason on stderr when the mujoco package is absent.
"""

import json
import os
import sys
import time
import tomllib

try:
    import mujoco
    import mujoco.rollout
    import numpy as np
except ImportError as e:  # the callers report "not measured" / SKIPPED with this reason
    print(f"mujoco absent: {e}", file=sys.stderr)
    sys.exit(3)

ARMS = ("left", "right")
ARM_JOINTS = 4
# The twin's bench state (twin/src/plant.rs, time_physics): pose, and 0.5 A on every drive.
BENCH_Q = [0.3, -0.5, 0.8, 0.2, -0.4, 0.6, -0.9, -0.3]
BENCH_CURRENT = 0.5
SUBSTEP = 1e-4


def drive_rows(robot_dir):
    """The eight drive rows (a table of four serves both arms)."""
    with open(os.path.join(robot_dir, "drives.toml"), "rb") as f:
        rows = tomllib.load(f)["joint"]
    return rows + rows if len(rows) == ARM_JOINTS else rows


def model(robot_dir, payload=(0.0, 0.0), friction=True):
    """The compiled MuJoCo model of the robot with `payload` kg at the TCPs."""
    spec = mujoco.MjSpec.from_file(os.path.join(robot_dir, "octotwin.urdf"))
    spec.option.timestep = SUBSTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    rows = drive_rows(robot_dir)
    for a, arm in enumerate(ARMS):
        for k in range(ARM_JOINTS):
            row = rows[a * ARM_JOINTS + k]
            joint = spec.joint(f"{arm}_{k + 1}")
            joint.armature = row["gear"] ** 2 * row["rotor_inertia"]
            if friction:
                joint.damping = [row["viscous"], 0.0, 0.0]
                joint.frictionloss = row["coulomb"]
            act = spec.add_actuator(name=f"{arm}_{k + 1}_motor", target=joint.name)
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.gear = [row["gear"] * row["kt"], 0, 0, 0, 0, 0]
        tcp = spec.body(f"{arm}_tcp")
        tcp.mass = payload[a]
        tcp.ipos = [0.0, 0.0, 0.0]
        tcp.inertia = [0.0, 0.0, 0.0]
        tcp.explicitinertial = True
    m = spec.compile()
    # qpos/qvel in the twin's joint order.
    order = [m.joint(f"{arm}_{k + 1}").qposadr[0] for arm in ARMS for k in range(ARM_JOINTS)]
    return m, np.array(order)


def agree(robot_dir):
    """Mass matrix and bias forces at each state read from stdin."""
    cache = {}
    for line in sys.stdin:
        if not line.strip():
            continue
        state = json.loads(line)
        payload = tuple(state["payload"])
        if payload not in cache:
            cache[payload] = model(robot_dir, payload, friction=False)
        m, order = cache[payload]
        d = mujoco.MjData(m)
        d.qpos[order] = state["q"]
        d.qvel[order] = state["qd"]
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        out = {
            "mass_matrix": full[np.ix_(order, order)].tolist(),
            "bias": d.qfrc_bias[order].tolist(),
        }
        print(json.dumps(out), flush=True)


def median_ns(run, steps, batches=21):
    """Median over `batches` of the time per step of `run()`, which does `steps` steps."""
    times = []
    for _ in range(batches):
        began = time.perf_counter()
        run()
        times.append((time.perf_counter() - began) * 1e9 / steps)
    times.sort()
    return times[len(times) // 2]


def bench(robot_dir):
    """ns per mj_step at the twin's bench state, friction and drives' torque on."""
    m, order = model(robot_dir)
    d = mujoco.MjData(m)

    def start():
        mujoco.mj_resetData(m, d)
        d.qpos[order] = BENCH_Q
        d.ctrl[:] = BENCH_CURRENT

    # The twin's control period: 10 substeps from the same state, over and over.
    steps = 10
    start()
    sig = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.zeros((1, mujoco.mj_stateSize(m, sig)))
    mujoco.mj_getState(m, d, initial[0], sig)
    control = np.full((1, steps, m.nu), BENCH_CURRENT)
    state = np.zeros((1, steps, initial.shape[1]))
    sensors = np.zeros((1, steps, 0))
    repeat = 200
    with mujoco.rollout.Rollout(nthread=0) as roll:

        def native():
            for _ in range(repeat):
                roll.rollout(m, d, initial, control, state=state, sensordata=sensors)

        native()  # warm up
        rollout_ns = median_ns(native, steps * repeat)

    def python_loop():
        for _ in range(repeat):
            start()
            for _ in range(steps):
                mujoco.mj_step(m, d)

    python_loop()
    python_ns = median_ns(python_loop, steps * repeat)
    print(
        json.dumps(
            {
                "version": mujoco.__version__,
                "rollout_step_ns": rollout_ns,
                "python_step_ns": python_ns,
            }
        )
    )


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("agree", "bench"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    {"agree": agree, "bench": bench}[sys.argv[1]](sys.argv[2])
