"""flightrl.fidelity: how faithful the replay is to the flight it came from (SPEC §13, `flightrl fidelity`).

- ``disturbance``: the camera's rotation between consecutive frames (optical flow, the target masked),
  minus the recorded gimbal motion: the disturbance as yaw and pitch rate, deg/s;
- ``spectrum``: power spectra, bands, dominant frequencies, gusts, and the fitted model
  (``flightrl.dataset.disturbance.AxisModel``) that ``wind="fitted"`` draws from;
- ``gimbal_id``: the recorded commands replayed open loop through the env's gimbal model, and a
  fitted one (rate lag, rate and acceleration limits);
- ``detection``: detector miss runs and jitter, recorded against the env's emulation;
- ``report``: the whole comparison as the JSON of SPEC §13; ``plots``: its figures.

Pure numpy functions over arrays; only ``report.measure_dataset`` decodes frames.
"""
