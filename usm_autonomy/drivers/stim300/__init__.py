"""STIM300 IMU: protocol facts, pure codec (bytes <-> SI samples) and the asyncio driver node.

``codec`` is importable without the driver (the simulator uses ``encode_datagram`` and
``encode_stream`` to emit real datagrams on its pty); ``driver`` adds pyserial and the bus.
"""

from __future__ import annotations

from usm_autonomy.drivers.stim300.codec import (
    CounterGapDetector,
    DecoderCounters,
    Sample,
    SampleBatch,
    Stim300Decoder,
    crc32_mpeg2,
    encode_configuration,
    encode_datagram,
    encode_special,
    encode_stream,
    stim300_crc,
)
from usm_autonomy.drivers.stim300.protocol import (
    NORMAL_DATAGRAMS,
    SPECIAL_DATAGRAMS,
    AccUnit,
    GyroUnit,
    Stim300Config,
    Stim300Error,
    status_health,
)
from usm_autonomy.drivers.stim300.special import ConfigurationDatagram, SpecialDatagram

__all__ = [
    "AccUnit",
    "ConfigurationDatagram",
    "CounterGapDetector",
    "DecoderCounters",
    "GyroUnit",
    "NORMAL_DATAGRAMS",
    "SPECIAL_DATAGRAMS",
    "Sample",
    "SampleBatch",
    "SpecialDatagram",
    "Stim300Config",
    "Stim300Decoder",
    "Stim300Error",
    "crc32_mpeg2",
    "encode_configuration",
    "encode_datagram",
    "encode_special",
    "encode_stream",
    "status_health",
    "stim300_crc",
]
