"""Save a grid of synthesised gimbal views, to look at what the replay environment's camera sees.

Row 1: AU-AIR (real 1920×1080 aerial JPEGs): a nadir parking-lot frame as the ground, a car cut
from another frame as the target. Row 2: the embedded sample flight, ingested; its first tile is
a recorded frame, the second the renderer's view at that frame's recorded pose, the rest other
poses. Each tile is labelled with its yaw/pitch.

    .venv/bin/python tools/render_grid.py --out docs/renders/grid.png
    .venv/bin/python tools/render_grid.py --dataset DATASET_DIR --out grid.png   # any flightrl dataset
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np

from flightrl.dataset import schema
from flightrl.dataset.load import FlightData, load_flight
from flightrl.env import camera
from flightrl.env.render import RenderState, SceneRenderer

REPO = Path(__file__).resolve().parents[1]
AUAIR = REPO.parent / "shared" / "data" / "real" / "auair_subset"
AUAIR_GROUND = "frame_20190829091111_x_0000249.jpg"  # nadir, ~15 m up: asphalt, grass, a building
AUAIR_TARGET = ("frame_20190829091111_x_0001973.jpg", 0)  # a white car seen from above, box 0

SCREEN = (960, 480)  # SPEC §1: the paper's PTZ screen
ALTITUDE_M = 10.0
HFOV_DEG = 80.0
# (label, yaw, pitch, target offset from the aim point (m), camera offset (m)): what the env visits.
POSES = [
    ("nominal", 0.0, -60.0, (0.0, 0.0), (0.0, 0.0)),
    ("yaw +30, off-centre", 30.0, -60.0, (1.5, -1.0), (0.0, 0.0)),
    ("looking down", 0.0, -88.0, (-1.0, 0.5), (0.0, 0.0)),
    ("wind drift + shake", 2.5, -57.0, (0.0, 0.0), (0.6, -0.4)),
    ("near the horizon", -20.0, -15.0, (2.0, 0.0), (0.0, 0.0)),
]


def auair_renderer(root: Path) -> SceneRenderer:
    annotations = {a["image_name"]: a for a in json.loads((root / "annotations.json").read_text())["annotations"]}

    def rgb(name: str) -> np.ndarray:
        return cv2.cvtColor(cv2.imread(str(root / "images" / name)), cv2.COLOR_BGR2RGB)

    name, index = AUAIR_TARGET
    box = annotations[name]["bbox"][index]
    car = rgb(name)[box["top"]:box["top"] + box["height"], box["left"]:box["left"] + box["width"]]
    ground_altitude = annotations[AUAIR_GROUND]["altitude"] / 1000.0  # AU-AIR logs millimetres
    return SceneRenderer.from_images(rgb(AUAIR_GROUND), car, *SCREEN, HFOV_DEG, altitude_m=ALTITUDE_M,
                                     ground_altitude_m=ground_altitude)


def sample_dataset(tmp: Path) -> Path:
    from flightrl.ingest.pipeline import ingest
    from flightrl.sample_flight import sample_flight_path

    bag = sample_flight_path(tmp / "cache", seconds=4, fps=10, width=960, height=480)
    ingest(bag, tmp / "dataset", detector="log", progress=False)
    return tmp / "dataset"


def state_for(label_pose, target_size_m: float) -> tuple[str, RenderState]:
    label, yaw, pitch, target_offset, cam_offset = label_pose
    hover = np.array([0.0, 0.0, ALTITUDE_M])
    aim, _ = camera.aim_point(hover, yaw, pitch)  # the target is placed from the undisturbed hover ...
    cam = hover + [*cam_offset, 0.0]  # ... and the wind moves the camera away from it
    return label, RenderState(cam, yaw, pitch, aim + target_offset, target_size_m)


def recorded_pose(flight: FlightData, renderer: SceneRenderer, size_m: float) -> tuple[int, RenderState]:
    """The patch frame's recorded pose, with the target where its box centre back-projects to."""
    i = renderer.patch_frame
    yaw, pitch = (float(a) for a in flight.state[i])
    cx, cy = flight.target[i, [schema.TX, schema.TY]] * [flight.width, flight.height]
    cam = np.array([0.0, 0.0, flight.metadata.altitude_m])
    f = camera.focal_px(flight.width, flight.metadata.camera.hfov_deg)
    xy, _ = camera.pixel_ray_to_ground(cx, cy, cam, yaw, pitch, f, flight.width, flight.height)
    return i, RenderState(cam, yaw, pitch, xy, size_m)


def labelled(image: np.ndarray, text: str, tile: tuple[int, int]) -> np.ndarray:
    image = cv2.resize(image, tile, interpolation=cv2.INTER_AREA)
    cv2.putText(image, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "renders" / "grid.png")
    parser.add_argument("--auair", type=Path, default=AUAIR, help="the AU-AIR subset folder")
    parser.add_argument("--dataset", type=Path, help="a flightrl dataset (default: the sample flight, ingested)")
    parser.add_argument("--tile", type=int, nargs=2, default=(384, 192), metavar=("W", "H"))
    parser.add_argument("--colours", type=int, default=256, help="palette size of the PNG (0 = full colour)")
    args = parser.parse_args()
    tile = tuple(args.tile)

    rows = []
    if args.auair.is_dir():
        renderer = auair_renderer(args.auair)
        row = []
        for pose in POSES:
            label, state = state_for(pose, 4.5)
            row.append(labelled(renderer.render(state), f"AU-AIR {label} ({state.yaw_deg:+.0f}, {state.pitch_deg:.0f})",
                                tile))
        rows.append(np.hstack(row))
    with tempfile.TemporaryDirectory() as tmp:
        flight = load_flight(args.dataset or sample_dataset(Path(tmp)))
        renderer = SceneRenderer(flight, *SCREEN, flight.metadata.camera.hfov_deg,
                                 altitude_m=flight.metadata.altitude_m)
        size_m = max(renderer.patch.size_m)  # the recorded target's own size, measured on its box
        i, state = recorded_pose(flight, renderer, size_m)
        recorded = dict(flight.frames(0, [i]))[i]
        row = [labelled(recorded, f"recorded frame {i} ({state.yaw_deg:+.0f}, {state.pitch_deg:.0f})", tile),
               labelled(renderer.render(state), "rendered at that pose", tile)]
        for pose in POSES[1:4]:
            label, state = state_for(pose, size_m)
            row.append(labelled(renderer.render(state), f"{label} ({state.yaw_deg:+.0f}, {state.pitch_deg:.0f})",
                                tile))
        rows.append(np.hstack(row))

    grid = np.vstack(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    image = Image.fromarray(grid)
    if args.colours:  # a palette keeps the committed PNG small; the renders themselves are full colour
        image = image.quantize(args.colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.FLOYDSTEINBERG)
    image.save(args.out, optimize=True)
    print(f"{args.out}: {grid.shape[1]}x{grid.shape[0]}, {args.out.stat().st_size / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
