"""`flightrl export RUN_DIR --onnx FILE [--npz FILE]`: the trained actor for onboard use."""

HELP = "export a trained actor as ONNX (and numpy weights) for onboard computers"
DESCRIPTION = (
    "Export the actor of RUN_DIR's best policy (RUN_DIR/best/, or --checkpoint latest): as ONNX (opset 17, "
    "any batch size; input `obs` (batch, obs_dim) float32: 15 policy inputs for a run with obs_delta, "
    "else the 11 observations, 4 more with policy_memory, 4 more with policy_drift, 3 x K more with policy_history K (flightrl.env.policy_input."
    "PolicyInput builds them step by step); output `action` (batch, 2) in [-1, 1]) and optionally as numpy weights "
    "that flightrl.train.export.NumpyPolicy runs without torch. The ONNX file is checked against torch."
)


def add_arguments(p):
    p.add_argument("run_dir", metavar="RUN_DIR", help="a `flightrl train --out` folder")
    p.add_argument("--onnx", required=True, metavar="FILE.onnx", help="where to write the ONNX actor")
    p.add_argument("--npz", metavar="FILE.npz", default=None, help="also write numpy weights here")
    p.add_argument("--checkpoint", choices=("best", "latest"), default="best",
                   help="best = RUN_DIR/best/, the lowest validation error seen in training (the latest "
                        "checkpoint if the run has none yet); latest = the last checkpoint")


def run(args) -> int:
    from flightrl.train.checkpoint import load_policy
    from flightrl.train.export import export_numpy, export_onnx, onnx_max_error

    _refuse_a_classical_run(args.run_dir)
    policy = load_policy(args.run_dir, args.checkpoint)
    agent = policy.agent
    onnx_path = export_onnx(agent, args.onnx)
    error = onnx_max_error(agent, onnx_path)
    print(f"wrote {onnx_path} from the {policy.describe()}: obs {agent.obs_dim} -> action {agent.act_dim}; "
          f"max |onnx - torch| = {error:.1e}")
    if args.npz:
        print(f"wrote {export_numpy(agent, args.npz)}")
    _onboard_notes(args.run_dir)
    return 0


def _refuse_a_classical_run(run_dir) -> None:
    """A tuned PID or tracker run has no actor: say so, and what runs it onboard, instead of "no checkpoint"."""
    from flightrl.errors import CheckpointError
    from flightrl.train import run_dir as names

    if not names.config_path(run_dir).is_file():
        return
    kind = names.read_config(run_dir).get("controller", "ddpg")
    if kind != "ddpg":
        runner = "flightrl.agents.tracker.KalmanTracker" if kind == "kalman" else "flightrl.agents.pid.PIDController"
        raise CheckpointError(f"this is a tuned {kind} run: it holds gains ({names.pid_path(run_dir)}), not a learned "
                              "actor, so there is nothing to export as ONNX", where=run_dir,
                              fix=f"onboard, run {runner} with those gains; export a `flightrl train` DDPG run instead")


def _onboard_notes(run_dir) -> None:
    """What the actor needs beside it onboard: a --residual actor is a correction on top of its baseline; a
    --policy-memory actor's last 4 inputs are filter states the caller keeps."""
    from flightrl.train import run_dir as names

    if not names.config_path(run_dir).is_file():  # a bare checkpoint folder: nothing says either
        return
    cfg = names.read_config(run_dir)
    if cfg.get("residual", "none") != "none":
        print(f"note: this is a residual policy: onboard, command = clip({cfg['residual']}(obs) + "
              f"{cfg['residual_scale']} x action, -1, 1), the {cfg['residual']} gains in {names.pid_path(run_dir)} "
              f"({'flightrl.agents.tracker.KalmanTracker' if cfg['residual'] == 'kalman' else 'flightrl.agents.pid.PIDController'}"
              " runs them)")
    memory, drift = cfg.get("policy_memory", False), cfg.get("policy_drift", False)
    history = int(cfg.get("policy_history", 0))
    if memory or drift or history:
        env = cfg["env"]
        specs = [f"obs_delta={bool(cfg.get('obs_delta', False))}"]
        if memory:
            specs.append(f"memory=MemorySpec(dt=1/{env['fps']:g}, servo_tau_s={env['response_tau_s']:g})")
        if drift:
            specs.append("drift=DriftSpec.for_env(EnvConfig.from_dict(config.json's \"env\")); its model of the "
                         "position hold and the jitter gain must be the aircraft's")
        if history:
            specs.append(f"history={history}")
        print(f"note: this policy has inputs with a state: onboard, build each input with "
              f"flightrl.env.policy_input.PolicyInput({', '.join(specs)}): start(obs) at the first "
              "frame, then advance(obs, new_episode) every frame")
