"""Settings of the Foxglove bridge (``hexfault foxglove``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hexfault.errors import ConfigError
from hexfault.runtime import keys
from hexfault.runtime.zconf import ZenohOptions

DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection


@dataclass
class FoxgloveConfig:
    """Bridge settings.

    Attributes:
        host: address the WebSocket server binds to (``0.0.0.0`` to serve other machines).
        port: its TCP port (0: any free port, logged at start).
        robots: only these robots (None: every robot); health is always bridged.
        name: instance name (health key ``hexfault/health/foxglove/<name>``), also the server
            name Foxglove shows.
        scene_period_s: at most one 3D scene per robot per this many seconds.
        queue_size: bound of the receive queue, samples (overflow is counted and dropped).
        health_period_s: health publication period, s.
        zenoh: Zenoh connection settings.
        layout_out: write the layout for ``robots`` to this file and exit (no bridge).
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    robots: list[str] | None = None
    name: str = "foxglove"
    scene_period_s: float = 0.2
    queue_size: int = 10_000
    health_period_s: float = 1.0
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    layout_out: str | None = None

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an impossible setting."""
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"--port must be 0..65535, got {self.port}")
        if self.scene_period_s <= 0 or self.queue_size < 1 or self.health_period_s <= 0:
            raise ConfigError("--scene-period, --queue-size and --health-period must be > 0")
        for r in self.robots or []:
            keys.validate_robot_id(r)
        keys.validate_name(self.name, "instance")
