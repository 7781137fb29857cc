#!/usr/bin/env python3
"""The rig's iceoryx2 payloads as ctypes structures, from protocol/PROTOCOL.md: every payload
is #[repr(C)] with each field aligned to its size and no implicit padding, so ctypes' natural
layout is the Rust layout. A Python iceoryx2 subscriber reads a sample's bytes with
`Telemetry.from_buffer_copy(data)`.

    python3 rig_payloads.py --layout-json    # sizes and field offsets, for the layout test
"""
import ctypes
import json
import sys

EVENT_TEXT_LEN = 128


class AccelSample(ctypes.Structure):
    """rig.AccelSample.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("t_ns", ctypes.c_uint64),
        ("publish_mono_ns", ctypes.c_uint64),
        ("base_accel_mps2", ctypes.c_double),
        ("mass_accel_mps2", ctypes.c_double),
        ("version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
    ]


class CoilCommand(ctypes.Structure):
    """rig.CoilCommand.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("answers_seq", ctypes.c_uint64),
        ("sample_t_ns", ctypes.c_uint64),
        ("publish_mono_ns", ctypes.c_uint64),
        ("level", ctypes.c_double),
        ("version", ctypes.c_uint32),
        ("state", ctypes.c_uint32),
        ("reason", ctypes.c_uint32),
        ("stage", ctypes.c_uint32),
    ]


class Telemetry(ctypes.Structure):
    """rig.Telemetry.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("t_ns", ctypes.c_uint64),
        ("base_accel_mps2", ctypes.c_double),
        ("mass_accel_mps2", ctypes.c_double),
        ("mass_disp_m", ctypes.c_double),
        ("mass_vel_mps", ctypes.c_double),
        ("base_disp_m", ctypes.c_double),
        ("base_vel_mps", ctypes.c_double),
        ("rel_disp_m", ctypes.c_double),
        ("energy_j", ctypes.c_double),
        ("decay_ratio", ctypes.c_double),
        ("zeta_eq", ctypes.c_double),
        ("period_s", ctypes.c_double),
        ("coil_level", ctypes.c_double),
        ("compute_ns", ctypes.c_uint64),
        ("sample_age_ns", ctypes.c_uint64),
        ("switch_count", ctypes.c_uint64),
        ("lost_samples", ctypes.c_uint64),
        ("rejected_samples", ctypes.c_uint64),
        ("version", ctypes.c_uint32),
        ("stage", ctypes.c_uint32),
        ("coil_state", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("fault", ctypes.c_uint32),
        ("coil_temperature_c", ctypes.c_double),
    ]


class Event(ctypes.Structure):
    """rig.Event.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("sample_seq", ctypes.c_uint64),
        ("t_ns", ctypes.c_uint64),
        ("mono_ns", ctypes.c_uint64),
        ("value_a", ctypes.c_double),
        ("value_b", ctypes.c_double),
        ("version", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("stage_from", ctypes.c_uint32),
        ("stage_to", ctypes.c_uint32),
        ("code", ctypes.c_uint32),
        ("coil", ctypes.c_uint32),
        ("text", ctypes.c_uint8 * EVENT_TEXT_LEN),
    ]


class RigStatus(ctypes.Structure):
    """rig.RigStatus.v3"""
    _fields_ = [
        ("last_seq", ctypes.c_uint64),
        ("last_t_ns", ctypes.c_uint64),
        ("samples", ctypes.c_uint64),
        ("lost_samples", ctypes.c_uint64),
        ("rejected_samples", ctypes.c_uint64),
        ("switch_count", ctypes.c_uint64),
        ("events", ctypes.c_uint64),
        ("uptime_s", ctypes.c_double),
        ("sample_rate_hz", ctypes.c_double),
        ("sigma", ctypes.c_double),
        ("zeta_eq_theory", ctypes.c_double),
        ("zeta_eq_live", ctypes.c_double),
        ("actuation_delay_s", ctypes.c_double),
        ("delay_limit_s", ctypes.c_double),
        ("measured_delay_s", ctypes.c_double),
        ("compute_p99_ns", ctypes.c_uint64),
        ("compute_max_ns", ctypes.c_uint64),
        ("version", ctypes.c_uint32),
        ("stage", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("coil_state", ctypes.c_uint32),
        ("armed", ctypes.c_uint32),
        ("fault", ctypes.c_uint32),
        ("samples_flowing", ctypes.c_uint32),
        ("realtime", ctypes.c_uint32),
        ("ident_f_on_hz", ctypes.c_double),
        ("ident_f_off_hz", ctypes.c_double),
        ("ident_sigma", ctypes.c_double),
        ("ident_zeta_on", ctypes.c_double),
        ("ident_zeta_off", ctypes.c_double),
        ("ident_zeta_eq", ctypes.c_double),
        ("ident_f_on_sd_hz", ctypes.c_double),
        ("ident_f_off_sd_hz", ctypes.c_double),
        ("ident_sigma_sd", ctypes.c_double),
        ("ident_switch_offset_s", ctypes.c_double),
        ("coil_temperature_c", ctypes.c_double),
        ("coil_power_w", ctypes.c_double),
        ("ident_samples", ctypes.c_uint64),
        ("ident_decays", ctypes.c_uint32),
        ("ident_flags", ctypes.c_uint32),
        ("thermal_state", ctypes.c_uint32),
        ("ident_refused", ctypes.c_uint32),
        ("sensor_health", ctypes.c_uint32),
        ("wait_fallbacks", ctypes.c_uint32),
    ]


class SimTruth(ctypes.Structure):
    """rig.SimTruth.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("t_ns", ctypes.c_uint64),
        ("disp_m", ctypes.c_double),
        ("vel_mps", ctypes.c_double),
        ("accel_mps2", ctypes.c_double),
        ("base_disp_m", ctypes.c_double),
        ("base_vel_mps", ctypes.c_double),
        ("base_accel_mps2", ctypes.c_double),
        ("k_eff_npm", ctypes.c_double),
        ("coil_current_a", ctypes.c_double),
        ("secondary_disp_m", ctypes.c_double),
        ("secondary_vel_mps", ctypes.c_double),
        ("energy_j", ctypes.c_double),
        ("version", ctypes.c_uint32),
        ("coil_applied", ctypes.c_uint32),
        ("attached", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
    ]


class DaqStatus(ctypes.Structure):
    """rig.DaqStatus.v3"""
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("mono_ns", ctypes.c_uint64),
        ("frames_ok", ctypes.c_uint64),
        ("crc_errors", ctypes.c_uint64),
        ("framing_errors", ctypes.c_uint64),
        ("seq_gaps", ctypes.c_uint64),
        ("bytes_read", ctypes.c_uint64),
        ("connects", ctypes.c_uint64),
        ("commands_written", ctypes.c_uint64),
        ("board_rate_hz", ctypes.c_double),
        ("version", ctypes.c_uint32),
        ("connected", ctypes.c_uint32),
        ("format", ctypes.c_uint32),
        ("board_protocol", ctypes.c_uint32),
    ]

PAYLOADS = [AccelSample, CoilCommand, Telemetry, Event, RigStatus, SimTruth, DaqStatus]


def layout() -> dict:
    """{type name: {"size": bytes, "offsets": {field: byte offset}}}."""
    return {
        p.__name__: {
            "size": ctypes.sizeof(p),
            "offsets": {name: getattr(p, name).offset for name, _ in p._fields_},
        }
        for p in PAYLOADS
    }


if __name__ == "__main__":
    if sys.argv[1:] == ["--layout-json"]:
        print(json.dumps(layout(), indent=1))
    else:
        print(__doc__)
