"""`flightrl export RUN_DIR --onnx FILE [--npz FILE]`: the trained actor for onboard use."""

HELP = "export a trained actor as ONNX (and numpy weights) for onboard computers"
DESCRIPTION = (
    "Export the actor of RUN_DIR's latest checkpoint: as ONNX (opset 17, any batch size; input `obs` "
    "(batch, 11) float32, output `action` (batch, 2) in [-1, 1]) and optionally as numpy weights that "
    "flightrl.train.export.NumpyPolicy runs without torch. The ONNX file is checked against torch."
)


def add_arguments(p):
    p.add_argument("run_dir", metavar="RUN_DIR", help="a `flightrl train --out` folder")
    p.add_argument("--onnx", required=True, metavar="FILE.onnx", help="where to write the ONNX actor")
    p.add_argument("--npz", metavar="FILE.npz", default=None, help="also write numpy weights here")


def run(args) -> int:
    from flightrl.train.checkpoint import load_checkpoint
    from flightrl.train.export import export_numpy, export_onnx, onnx_max_error

    ckpt = load_checkpoint(args.run_dir, restore_torch_rng=False)
    onnx_path = export_onnx(ckpt.agent, args.onnx)
    error = onnx_max_error(ckpt.agent, onnx_path)
    print(f"wrote {onnx_path} (step {ckpt.step}, obs {ckpt.agent.obs_dim} -> action {ckpt.agent.act_dim}; "
          f"max |onnx - torch| = {error:.1e})")
    if args.npz:
        print(f"wrote {export_numpy(ckpt.agent, args.npz)}")
    return 0
