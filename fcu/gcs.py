"""The vehicle's ground-station services: MAVLink link, parameters, missions, commands, telemetry."""

from __future__ import annotations

from fcu.mavlink.link import GcsLink


class GcsServices:
    """Everything MAVLink on the vehicle, wired to the vehicle's parts."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        hal = vehicle.hal
        self.link = GcsLink(hal.link_channels(), hal.link_read, hal.link_write, hal.now_us,
                            on_error=lambda text: vehicle.send_statustext(text))

    def receive(self) -> None:
        self.link.service()

    def send(self) -> None:
        pass

    def mission_nav_items(self) -> int:
        return 0

    def manual_attitude(self, sp, dt):
        raise NotImplementedError
