"""Every vector of stim300_vectors.json decodes exactly; the corrupted ones behave as stated."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from usm_autonomy.drivers.stim300.codec import Stim300Decoder, crc32_mpeg2, stim300_crc
from usm_autonomy.drivers.stim300.protocol import NORMAL_DATAGRAMS, GyroUnit, Stim300Config
from usm_autonomy.drivers.stim300.special import ConfigurationDatagram

VALID_NAMES = [
    "rate_acc_incl_10g",
    "rate_acc_incl_temp_5g",
    "rate_acc_incl_temp_aux_10g",
    "rate_only_incremental_angle_startup",
    "rate_temp_negative_temps_edge_trailer",
    "rate_acc_80g_overload",
    "rate_acc_incl_10g_crlf",
    "real_device_capture_0xAF_reconstructed",
]


def _config(v: dict[str, Any], aux_signed: bool = True) -> Stim300Config:
    c = v["config"]
    unit = GyroUnit.INCREMENTAL_ANGLE if c["gyro_output_unit"] == "incremental_angle" else 0
    return Stim300Config(gyro_unit=unit, acc_range_g=c["acc_range_g"] or 10, aux_signed=aux_signed)


def _by_name(vectors: dict[str, Any], name: str) -> dict[str, Any]:
    return next(v for v in vectors["valid"] if v["name"] == name)


def test_crc_check_value_and_catalogue(vectors: dict[str, Any]) -> None:
    assert crc32_mpeg2(b"123456789") == int(vectors["crc"]["check_ascii_123456789"], 16)
    for row in vectors["datagram_catalogue"]:
        spec = NORMAL_DATAGRAMS[int(row["id"], 16)]
        assert spec.bytes_before_crc == row["bytes_before_crc"]
        assert spec.dummy_bytes == row["dummy_bytes"]
        assert spec.length == row["length_no_crlf"]
        assert spec.has_acc == row["acc"] and spec.has_incl == row["incl"]
        assert (spec.ext == "aux") == row.get("aux", False)
        assert (spec.ext == "pps") == row.get("pps", False)


@pytest.mark.parametrize("name", VALID_NAMES)
def test_valid_vector_decodes_exactly(vectors: dict[str, Any], name: str) -> None:
    v = _by_name(vectors, name)
    raw = bytes.fromhex(v["hex"])
    spec = NORMAL_DATAGRAMS[v["datagram_id"]]
    assert [(f.name, f.offset, f.size) for f in spec.layout()] == [
        (f["field"], f["offset"], f["size"]) for f in v["layout"]
    ]
    n_cov = v["crc_input_length_bytes_excluding_dummy"]
    assert stim300_crc(raw[:n_cov]) == int(v["crc_hex"], 16)
    dec = Stim300Decoder(_config(v), auto_configure=False)
    batch = dec.feed_batch(raw)
    assert len(batch) == 1
    assert dec.counters.good == 1 and dec.counters.crc_failed == 0
    assert dec.counters.skipped_bytes == 0 and dec.pending_bytes == 0
    assert dec.counters.trailer_bytes == (2 if v["config"]["crlf_termination"] else 0)
    counts, native = batch.counts[0], batch.native[0]
    e = v["expected"]
    # raw counts and native units exactly (tolerance 0), SI within 1e-12 relative
    assert counts[0:3].tolist() == v["raw"]["gyro_counts"]
    gyro_native = e.get("gyro_deg_s") or e.get("gyro_deg_per_sample")
    gyro_si = e.get("gyro_rad_s") or e.get("gyro_rad_per_sample")
    assert native[0:3].tolist() == gyro_native
    np.testing.assert_allclose(batch.si[0, 0:3], gyro_si, rtol=1e-12, atol=0)
    assert counts[3] == e["status_gyro"]
    for block, col in (("acc", 4), ("incl", 8)):
        if f"{block}_g" in e:
            assert counts[col : col + 3].tolist() == v["raw"][f"{block}_counts"]
            assert native[col : col + 3].tolist() == e[f"{block}_g"]
            np.testing.assert_allclose(batch.si[0, col : col + 3], e[f"{block}_m_s2"], rtol=1e-12)
            assert counts[col + 3] == e[f"status_{block}"]
    for cluster, col in (("gyro", 12), ("acc", 16), ("incl", 20)):
        if f"temp_{cluster}_c" in e:
            assert native[col : col + 3].tolist() == e[f"temp_{cluster}_c"]
            assert counts[col + 3] == e[f"status_temp_{cluster}"]
    assert counts[26] == e["counter"] and counts[27] == e["latency_us"]
    sample = Stim300Decoder(_config(v), auto_configure=False).feed(raw)[0]
    assert sample.counter == e["counter"] and sample.latency_us == e["latency_us"]
    assert sample.status_gyro == e["status_gyro"]
    if "aux_v_if_twos_complement" in e:
        assert sample.aux_v == e["aux_v_if_twos_complement"]
        assert sample.status_ext == e["status_aux"]
        assert sample.ext_raw == v["raw"]["aux_counts_unsigned"]
        unsigned = Stim300Decoder(_config(v, aux_signed=False), auto_configure=False)
        assert unsigned.feed(raw)[0].aux_v == e["aux_v_if_unsigned"]
    else:
        assert sample.aux_v is None and sample.ext_raw is None
    assert (sample.acc is None) == ("acc_g" not in e)
    assert (sample.temp_gyro_c is None) == ("temp_gyro_c" not in e)


def test_status_bits_of_the_vectors(vectors: dict[str, Any]) -> None:
    startup = Stim300Decoder(auto_configure=False).feed(
        bytes.fromhex(_by_name(vectors, "rate_only_incremental_angle_startup")["hex"])
    )[0]
    assert startup.status_gyro == 0x40 and startup.status_any == 0x40
    overload = Stim300Decoder(Stim300Config(acc_range_g=80)).feed(
        bytes.fromhex(_by_name(vectors, "rate_acc_80g_overload")["hex"])
    )[0]
    assert overload.statuses() == {"gyro": 0, "acc": 0x14}


def test_configuration_vector(vectors: dict[str, Any]) -> None:
    c = vectors["configuration"][0]
    raw = bytes.fromhex(c["hex"])
    dec = Stim300Decoder()
    assert dec.feed(raw) == []
    (sp,) = dec.pop_specials()
    cfg = sp.decoded
    assert isinstance(cfg, ConfigurationDatagram) and sp.error == ""
    e = c["expected"]
    assert cfg.revision == e["revision_char"] and cfg.firmware_revision == e["firmware_revision"]
    assert cfg.sample_rate_hz == e["sample_rate_hz"]
    assert cfg.ext_in_datagram == e["byte3_bit4_set"]
    assert cfg.temperature_included == e["temperature_included"]
    assert cfg.inclination_included == e["inclination_included"]
    assert cfg.acceleration_included == e["acceleration_included"]
    assert cfg.crlf == e["normal_datagram_crlf"]
    assert cfg.bit_rate == e["bit_rate"] and cfg.stop_bits == e["stop_bits"]
    assert cfg.parity == e["parity"] and cfg.line_termination == e["line_termination_120ohm"]
    assert cfg.gyro_unit_code == e["gyro_output_unit_code"]
    assert cfg.acc_unit_code == e["acc_output_unit_code"]
    assert cfg.incl_unit_code == e["incl_output_unit_code"]
    for filt in (cfg.gyro_lp_filter_hz, cfg.acc_lp_filter_hz, cfg.incl_lp_filter_hz):
        assert filt == (e["lp_filter_hz_all_axes"],) * 3
    assert cfg.pps_input == e["byte14_bit3_pps_input"]
    assert cfg.acc_range_g == (e["acc_range_g"],) * 3
    assert f"0x{cfg.normal_datagram_id:02X}" == e["implied_normal_datagram_id_on_aux_unit"]
    pps = cfg.replace(pps_input=True)
    assert f"0x{pps.normal_datagram_id:02X}" == e["implied_normal_datagram_id_on_pps_unit_rev31"]
    # the decoder reconfigured itself from it
    assert dec.config.datagram_id == 0xAF and dec.config.ranges == (10, 10, 10)
    assert dec.configuration == cfg
    assert cfg.to_payload() == raw[1:22]


def test_bad_crc_vector(vectors: dict[str, Any]) -> None:
    v = next(c for c in vectors["corrupted"] if c["name"] == "bad_crc")
    raw = bytes.fromhex(v["hex"])
    assert stim300_crc(raw[:59]) == int(v["expected_behaviour"]["crc_check"].split()[-1][:-1], 16)
    dec = Stim300Decoder()
    assert dec.feed(raw) == []
    c = dec.counters
    assert c.good == 0 and c.crc_failed >= 1
    assert c.bytes_fed == c.good_bytes + c.trailer_bytes + c.skipped_bytes + dec.pending_bytes


def test_truncated_vector_waits_then_recovers_next_frame(vectors: dict[str, Any]) -> None:
    v = next(c for c in vectors["corrupted"] if c["name"] == "truncated")
    dec = Stim300Decoder()
    assert dec.feed(bytes.fromhex(v["hex"])) == []
    assert dec.pending_bytes == 30 and dec.counters.skipped_bytes == 0  # kept, waiting
    sv = v["stream_variant"]
    dec = Stim300Decoder(Stim300Config(acc_range_g=10))
    out = dec.feed(bytes.fromhex(sv["hex"]))
    assert len(out) == sv["expected_measurements_emitted"]
    assert dec.counters.skipped_bytes == sv["expected_bytes_discarded"]
    ref = Stim300Decoder().feed(
        bytes.fromhex(_by_name(vectors, sv["expected_first_measurement"])["hex"])
    )
    assert out[0]._replace(offset=0) == ref[0]


def test_truncated_then_valid_fed_byte_by_byte(vectors: dict[str, Any]) -> None:
    sv = next(c for c in vectors["corrupted"] if c["name"] == "truncated")["stream_variant"]
    dec = Stim300Decoder()
    out = []
    for b in bytes.fromhex(sv["hex"]):
        out += dec.feed(bytes([b]))
    assert len(out) == 1 and dec.counters.skipped_bytes == 30 and dec.pending_bytes == 0


def test_garbage_prefix_with_false_id(vectors: dict[str, Any]) -> None:
    v = next(c for c in vectors["corrupted"] if c["name"] == "garbage_prefix_with_false_id")
    dec = Stim300Decoder()
    out = dec.feed(bytes.fromhex(v["hex"]))
    e = v["expected_behaviour"]
    assert len(out) == e["measurements_emitted"]
    assert dec.counters.skipped_bytes == e["bytes_discarded"]
    assert out[0].offset == 7
    ref = Stim300Decoder().feed(bytes.fromhex(_by_name(vectors, e["first_measurement"])["hex"]))
    assert out[0]._replace(offset=0) == ref[0]


def test_stream_125hz(vectors: dict[str, Any]) -> None:
    s = vectors["stream_125hz"]
    dec = Stim300Decoder()
    out = dec.feed(bytes.fromhex(s["hex"]))
    assert [x.counter for x in out] == [96, 112, 128]
    assert [x.offset for x in out] == [0, 63, 126]
    assert dec.counters.good == 3 and dec.counters.skipped_bytes == 0
