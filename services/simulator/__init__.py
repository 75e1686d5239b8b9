"""hexfault.simulator: the MuJoCo hexapod, its faults, data sets and MAVLink telemetry.

See ``docs/simulator.md``. :data:`DATA_VERSION` changes whenever the same seed would give
different data (model, gait, presets, noise, or the extended features), so caches of simulated
data or of models trained on it can key on it.
"""

DATA_VERSION = "4"
