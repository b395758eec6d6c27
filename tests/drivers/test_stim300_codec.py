"""Encode -> decode round trips, special datagrams, status mapping and command framing."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.drivers.stim300.codec import (
    CounterGapDetector,
    Stim300Decoder,
    encode_configuration,
    encode_datagram,
    encode_special,
    encode_stream,
)
from usm_autonomy.drivers.stim300.protocol import (
    NORMAL_DATAGRAMS,
    SPECIAL_DATAGRAMS,
    AccUnit,
    GyroUnit,
    Stim300Config,
    Stim300Error,
    describe_status,
    normal_command,
    parse_utility_reply,
    status_health,
    utility_command,
    utility_crc8,
)
from usm_autonomy.drivers.stim300.special import (
    ConfigurationDatagram,
    ExtendedErrorDatagram,
    PartNumberDatagram,
    SerialNumberDatagram,
)


def _random_fields(did: int, n: int, rng: np.random.Generator, cfg: Stim300Config) -> dict:
    spec = NORMAL_DATAGRAMS[did]
    f: dict[str, object] = {"gyro": rng.uniform(-8, 8, (n, 3))}
    if spec.has_acc:
        f["acc"] = rng.uniform(-150, 150, (n, 3))
    if spec.has_incl:
        f["incl"] = rng.uniform(-19, 19, (n, 3))
    for cluster in spec.temp_clusters:
        f[f"temp_{cluster}_c"] = rng.uniform(-40, 85, (n, 3))
    if spec.ext == "aux":
        f["aux_v"] = rng.uniform(-2.4, 2.4, n)
    elif spec.ext == "pps":
        f["ext_raw"] = rng.integers(0, 1 << 24, n)
    f["status_gyro"] = rng.integers(0, 256, n)
    f["status_acc"] = rng.integers(0, 256, n)
    f["status_incl"] = rng.integers(0, 256, n)
    f["status_ext"] = rng.integers(0, 256, n)
    if spec.temp_clusters:
        f["status_temp"] = rng.integers(0, 256, (n, len(spec.temp_clusters)))
    f["counter"] = rng.integers(0, 256, n)
    f["latency_us"] = rng.integers(0, 65536, n)
    return f


@pytest.mark.parametrize("did", sorted(NORMAL_DATAGRAMS))
@pytest.mark.parametrize("crlf", [False, True])
def test_round_trip_every_identifier(did: int, crlf: bool) -> None:
    rng = np.random.default_rng(did + 1000 * crlf)
    cfg = Stim300Config(acc_range_g=80, crlf=crlf)
    n = 50
    fields = _random_fields(did, n, rng, cfg)
    data = encode_stream(did, config=cfg, **fields)
    spec = NORMAL_DATAGRAMS[did]
    assert len(data) == n * (spec.length + 2 * crlf)
    dec = Stim300Decoder(cfg, auto_configure=False)
    batch = dec.feed_batch(data)
    assert len(batch) == n and dec.counters.crc_failed == 0
    assert dec.counters.trailer_bytes == 2 * n * crlf
    _, si = cfg.scales()
    gyro = np.asarray(fields["gyro"])
    # quantised to the nearest count: within half an LSB
    assert np.abs(batch.si[:, 0:3] - gyro).max() <= 0.5 * si[0] * (1 + 1e-9)
    assert batch.counts[:, 26].tolist() == np.asarray(fields["counter"]).tolist()
    assert batch.counts[:, 27].tolist() == np.asarray(fields["latency_us"]).tolist()
    assert batch.counts[:, 3].tolist() == np.asarray(fields["status_gyro"]).tolist()
    samples = batch.samples()
    assert [s.datagram_id for s in samples] == [did] * n
    if spec.has_acc:
        acc = np.asarray(fields["acc"])
        assert np.abs(np.array([s.acc for s in samples]) - acc).max() <= 0.5 * si[4] * (1 + 1e-9)
    if spec.ext == "aux":
        aux = np.array([s.aux_v for s in samples])
        assert np.abs(aux - np.asarray(fields["aux_v"])).max() <= 0.5 * 5 / 2**24 * (1 + 1e-9)
    if spec.ext == "pps":
        assert [s.ext_raw for s in samples] == np.asarray(fields["ext_raw"]).tolist()
        assert all(s.aux_v is None for s in samples)
    if spec.temp_clusters:
        st = np.asarray(fields["status_temp"])
        assert [list(s.status_temp) for s in samples] == st.tolist()
        names = [f"temp_{c}" for c in spec.temp_clusters]
        assert (
            list(samples[0].statuses())[-len(names) - (spec.ext is not None) :][: len(names)]
            == names
        )


def test_encode_datagram_single_matches_stream_and_status_any() -> None:
    one = encode_datagram(
        0x91,
        gyro=(0.1, -0.2, 0.3),
        acc=(0.0, 0.0, 9.80665),
        status_gyro=0x01,
        status_acc=0x10,
        counter=300,
        latency_us=12,
    )
    s = Stim300Decoder().feed(one)[0]
    assert s.counter == 300 % 256 and s.latency_us == 12
    assert s.status_any == 0x11  # OR, not a sum
    assert s.acc is not None and abs(s.acc[2] - 9.80665) < 1e-5
    assert s.incl is None and s.temp_gyro_c is None


def test_saturation_like_the_unit() -> None:
    s = Stim300Decoder().feed(encode_datagram(0x90, gyro=(100.0, -100.0, 0.0)))[0]
    lsb = np.deg2rad(2.0**-14)
    assert s.gyro[0] == pytest.approx((2**23 - 1) * lsb) and s.gyro[1] == pytest.approx(
        -(2**23) * lsb
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"datagram_id": 0x95, "gyro": (0, 0, 0)}, "not a normal-mode"),
        ({"datagram_id": 0x91, "gyro": (0, 0, 0)}, "needs acc"),
        ({"datagram_id": 0x90, "gyro": (0, 0, 0), "acc": (0, 0, 0)}, "carries no acc"),
        ({"datagram_id": 0x90, "gyro": (float("nan"), 0, 0)}, "finite"),
        ({"datagram_id": 0x98, "gyro": (0, 0, 0)}, "aux_v or ext_raw"),
        ({"datagram_id": 0x90, "gyro": (0, 0, 0), "aux_v": 1.0}, "no AUX/PPS"),
        ({"datagram_id": 0x90, "gyro": (0, 0, 0), "latency_us": 70000}, "latency_us"),
        ({"datagram_id": 0x90, "gyro": (0, 0)}, "shape"),
    ],
)
def test_encoder_rejects_bad_input(kwargs: dict, match: str) -> None:
    did = kwargs.pop("datagram_id")
    with pytest.raises(Stim300Error, match=match):
        encode_datagram(did, **kwargs)


def test_incremental_units_and_ranges() -> None:
    cfg = Stim300Config(
        gyro_unit=GyroUnit.INCREMENTAL_ANGLE, acc_unit=AccUnit.INCREMENTAL_VELOCITY, acc_range_g=5
    )
    data = encode_datagram(0x91, gyro=(1e-3, 0.0, -1e-3), acc=(0.05, 0.0, 0.0784), config=cfg)
    s = Stim300Decoder(cfg).feed(data)[0]
    assert s.gyro[0] == pytest.approx(1e-3, abs=np.deg2rad(2.0**-21))
    assert s.acc is not None and s.acc[2] == pytest.approx(0.0784, abs=2.0**-23)
    # the same bytes read with a 10 g rate configuration give other numbers
    assert Stim300Decoder().feed(data)[0].gyro != s.gyro
    with pytest.raises(Stim300Error, match="acc_range_g"):
        Stim300Config(acc_range_g=16)


def test_configuration_in_stream_reconfigures_later_datagrams() -> None:
    cfg5 = Stim300Config(acc_range_g=5)
    frame5 = encode_datagram(0x91, gyro=(0, 0, 0), acc=(0.0, 0.0, 9.80665), config=cfg5)
    conf = encode_configuration(ConfigurationDatagram(acc_range_g=(5, 5, 5)))
    dec = Stim300Decoder(Stim300Config(acc_range_g=10))
    before, after = dec.feed(frame5 + conf + frame5), None
    assert len(before) == 2
    after = before[1]
    assert before[0].acc is not None and after.acc is not None
    assert before[0].acc[2] == pytest.approx(2 * 9.80665, rel=1e-4)  # read as 10 g: wrong
    assert after.acc[2] == pytest.approx(9.80665, rel=1e-4)  # after the configuration: right
    assert dec.config.ranges == (5, 5, 5)
    fixed = Stim300Decoder(Stim300Config(acc_range_g=10), auto_configure=False)
    assert fixed.feed(frame5 + conf + frame5)[1].acc[2] == pytest.approx(2 * 9.80665, rel=1e-4)


def test_special_datagrams_round_trip_and_crlf_ids() -> None:
    part = PartNumberDatagram("84167-000012-0301", "G")
    serial = SerialNumberDatagram("N25581846020020")
    err = ExtendedErrorDatagram((1 << 101) | (1 << 16))
    stream = (
        encode_special(0xB3, part.to_payload())
        + encode_special(0xB7, serial.to_payload())
        + encode_configuration(ConfigurationDatagram(crlf=True), crlf=True)
        + encode_special(0xBE, err.error_bits.to_bytes(16, "big"))
        + encode_special(0xD1, bytes(35))
        + encode_datagram(0x90, gyro=(0, 0, 0), crlf=True)
    )
    dec = Stim300Decoder()
    out = dec.feed(stream)
    assert len(out) == 1
    specials = dec.pop_specials()
    assert [s.datagram_id for s in specials] == [0xB3, 0xB7, 0xBD, 0xBE, 0xD1]
    assert dec.part_number == part and dec.part_number.acc_range_g == 10
    assert dec.serial_number is not None and dec.serial_number.serial_number == serial.serial_number
    assert dec.extended_error is not None and dec.extended_error.set_bits == [16, 101]
    assert dec.config.crlf is True
    assert dec.counters.trailer_bytes == 2 * 4  # 0xB3, 0xB7, 0xBD and the normal datagram
    assert dec.counters.special == 5 and dec.counters.skipped_bytes == 0
    assert dec.pop_specials() == []


def test_special_with_nonsense_payload_is_counted_not_raised() -> None:
    bad_serial = encode_special(0xB5, b"X" + bytes(14))
    dec = Stim300Decoder()
    assert dec.feed(bad_serial) == []
    (sp,) = dec.pop_specials()
    assert sp.decoded is None and "start with 'N'" in sp.error
    assert dec.counters.special_errors == 1 and dec.counters.good == 1
    with pytest.raises(Stim300Error):
        encode_special(0x90, bytes(3))
    with pytest.raises(Stim300Error, match="payload"):
        encode_special(0xBC, bytes(3))
    assert set(SPECIAL_DATAGRAMS) >= {0xB1, 0xB3, 0xB5, 0xB7, 0xBC, 0xBD}


def test_status_mapping_per_cluster() -> None:
    assert status_health({"gyro": 0, "acc": 0}) == (HealthLevel.OK, "")
    level, text = status_health({"gyro": 0x40, "acc": 0x40})
    assert level is HealthLevel.DEGRADED and "start-up" in text  # not an integrity error
    level, text = status_health({"gyro": 0, "acc": 0x14})
    assert level is HealthLevel.DEGRADED and text == "acc: overload on Z"
    assert status_health({"incl": 0x80})[0] is HealthLevel.FAILED
    assert status_health({"gyro": 0x09})[0] is HealthLevel.FAILED
    assert describe_status(0x20, "temp_gyro") == [
        (HealthLevel.DEGRADED, "temp_gyro: outside operating conditions")
    ]
    with pytest.raises(Stim300Error):
        describe_status(256)


def test_commands_and_utility_crc() -> None:
    assert normal_command("C") == b"C\r"
    with pytest.raises(Stim300Error):
        normal_command("Q")
    # the datasheet examples (reference sec. 1.2)
    assert utility_crc8(b"#UTILITYMODE,") == 234
    assert utility_crc8(b"$isn,") == 28
    assert utility_crc8(b"#isn,0,N2558184602002,") == 32
    assert utility_command("isn") == b"$isn,28\r"
    assert parse_utility_reply(b"#isn,0,N2558184602002,32\r") == ("isn", 0, ["N2558184602002"])
    with pytest.raises(Stim300Error, match="CRC-8"):
        parse_utility_reply(b"#isn,0,N2558184602002,33\r")


def test_counter_gap_detector_learns_step() -> None:
    det = CounterGapDetector(learn=4)
    counters = [(16 * k) % 256 for k in range(10)]
    assert [det.update(c) for c in counters] == [0] * 10
    assert det.step == 16
    assert det.update((16 * 12) % 256) == 2  # two datagrams missed
    assert det.gaps == 1 and det.missing == 2
