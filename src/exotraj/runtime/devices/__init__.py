"""Devices behind one interface: replay of recorded trials, a TCP link to a microcontroller."""

from exotraj.runtime.devices.base import Device, SensorFrame, open_device

__all__ = ["Device", "SensorFrame", "open_device"]
