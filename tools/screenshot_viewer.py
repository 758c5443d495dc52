"""A screenshot of the rerun viewer showing evaluation episodes, taken headless (for docs/).

Steps: (1) unless ``--rrd`` is given, fly two controllers (PID with default gains, the IBVS law)
over one square-path episode of ``--dataset`` with the camera rendered, and record them with
``flightrl.viz.record_eval_episodes``; (2) serve the recording with rerun's web viewer
(``rerun FILE --web-viewer``); (3) open it in headless Chromium (software WebGL, SwiftShader)
driven over the DevTools protocol, wait for it to draw, and save the screenshot as a PNG.

    apt-get install -y chromium          # Debian's Chromium; nothing else is needed
    .venv/bin/python tools/screenshot_viewer.py --dataset demo_out/dataset --out docs/viewer-eval.png
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--hide-scrollbars"]


def record_episodes(dataset: Path, out: Path, steps: int, seed: int) -> Path:
    """PID and IBVS on the same seed, square path, continuous wind, camera rendered."""
    import gymnasium

    import flightrl
    from flightrl.agents.pid import IBVSController, IBVSGains, PIDController, PIDGains
    from flightrl.viz import record_eval_episodes, rollout

    env = gymnasium.make(flightrl.ENV_ID, dataset=str(dataset), render_mode="rgb_array", wind="continuous",
                         path="square", terminate_on_engage=False, terminate_on_out_of_frame=False)
    config = env.unwrapped.config
    controllers = {"pid": PIDController(PIDGains(), config.dt), "ibvs": IBVSController(IBVSGains.for_env(config))}
    episodes = {}
    for name, controller in controllers.items():
        controller.reset()
        episodes[name] = rollout(env, lambda obs, c=controller: c.act(obs[None])[0], seed=seed, render=True,
                                 max_steps=steps)
    return record_eval_episodes(out, episodes)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start(argv: list[str], **kwargs) -> subprocess.Popen:
    """A child in its own process group: `rerun` and Chromium start helpers that must end with them."""
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            **kwargs)


def stop(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=20)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        os.killpg(process.pid, signal.SIGKILL)


def wait_for_http(url: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return response.read().decode()
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


async def capture(devtools_port: int, wait_s: float, width: int, height: int) -> bytes:
    """Wait ``wait_s`` (real time: the viewer is WebAssembly, decoding in the background), then screenshot."""
    import aiohttp

    pages = json.loads(wait_for_http(f"http://127.0.0.1:{devtools_port}/json", 30))
    ws_url = next(p["webSocketDebuggerUrl"] for p in pages if p.get("type") == "page")
    async with aiohttp.ClientSession() as session, session.ws_connect(ws_url, max_msg_size=0) as ws:
        async def call(i: int, method: str, params: dict | None = None) -> dict:
            await ws.send_json({"id": i, "method": method, "params": params or {}})
            while True:
                message = json.loads((await ws.receive()).data)
                if message.get("id") == i:
                    return message.get("result", {})

        await call(1, "Emulation.setDeviceMetricsOverride",
                   {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
        await asyncio.sleep(wait_s)
        result = await call(2, "Page.captureScreenshot", {"format": "png"})
    return base64.b64decode(result["data"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rrd", type=Path, help="an existing recording (default: record PID vs IBVS on --dataset)")
    parser.add_argument("--dataset", type=Path, help="a flightrl dataset folder (e.g. `flightrl demo`'s)")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "viewer-eval.png")
    parser.add_argument("--steps", type=int, default=240, help="steps of the recorded episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="1600x1000", help="browser window, WIDTHxHEIGHT")
    parser.add_argument("--save-width", type=int, default=1280, help="width of the saved PNG (keeps docs/ small)")
    parser.add_argument("--wait", type=float, default=120.0, help="seconds to let the viewer load and draw")
    args = parser.parse_args()

    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if chromium is None:
        sys.exit("no Chromium found: `apt-get install -y chromium` (Debian), or pass its folder on PATH")
    width, height = (int(v) for v in args.size.split("x"))
    rerun_cli = Path(sys.executable).parent / "rerun"
    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd
        if rrd is None:
            if args.dataset is None:
                sys.exit("pass --rrd FILE or --dataset DIR")
            rrd = record_episodes(args.dataset, Path(tmp) / "eval.rrd", args.steps, args.seed)
            print(f"recorded {rrd} ({rrd.stat().st_size / 1e6:.1f} MB)")
        web_port, grpc_port, devtools_port = free_port(), free_port(), free_port()
        env = {**os.environ, "RERUN_ANALYTICS": "0", "BROWSER": "true"}  # BROWSER: do not open a desktop browser
        server = start([str(rerun_cli), str(rrd), "--web-viewer", "--web-viewer-port", str(web_port),
                        "--port", str(grpc_port)], env=env)
        browser = None
        try:
            wait_for_http(f"http://127.0.0.1:{web_port}", 60)
            proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            url = f"http://127.0.0.1:{web_port}/?url={proxy}&renderer=webgl"
            browser = start([chromium, *CHROMIUM_FLAGS, f"--remote-debugging-port={devtools_port}",
                             f"--user-data-dir={tmp}/chromium", f"--window-size={width},{height}", url])
            png = asyncio.run(capture(devtools_port, args.wait, width, height))
        finally:
            for process in (browser, server):
                if process is not None:
                    stop(process)
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if args.save_width and image.shape[1] > args.save_width:
        scale = args.save_width / image.shape[1]
        image = cv2.resize(image, (args.save_width, round(image.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({image.shape[1]}x{image.shape[0]}, {args.out.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
