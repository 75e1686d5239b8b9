"""hexfault.simulator: the MuJoCo hexapod, its faults, data sets and MAVLink telemetry.

See ``docs/simulator.md``. :data:`DATA_VERSION` changes whenever the same seed would give
different data (model, gait, presets, noise, or the extended features), so caches of simulated
data or of models trained on it can key on it.
"""

from hexfault._exports import lazy

DATA_VERSION = "4"

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("LiveSimConfig", "SimConfig"),
    "dataset": ("simulate_dataset",),
    "gait": ("Gait", "GaitParams"),
    "live": ("run_live",),
    "main": ("main",),
    "mavlink_out": ("MavlinkSender",),
    "presets": ("run_config", "run_specs"),
    "sim": ("HexapodSim", "RunConfig", "FaultSpec", "simulate_run", "FAULT_MODES",
            "UNSEEN_FAULT_MODES"),
})
__all__ += ["DATA_VERSION"]
