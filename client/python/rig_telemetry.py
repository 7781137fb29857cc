#!/usr/bin/env python3
"""Read a rig's telemetry and events from shared memory (iceoryx2's Python binding, the
same version as rigd) for a while, and say what arrived: how many telemetry samples, how
many were missing from their sequence (gaps), the last stage and the events.

    pip install iceoryx2==0.10.0
    python3 rig_telemetry.py --rig bench --seconds 5 [--json]
"""
import argparse
import json
import sys
import time

import iceoryx2 as iox2

import rig_payloads as rp

STAGES = ["idle", "armed", "shock", "residual", "fault"]


def typed(cls, name):
    """The payload class with the iceoryx2 type name rigd registered it under."""
    cls.type_name = staticmethod(lambda: name)
    return cls


def open_subscriber(node, rig, suffix, payload):
    svc = (
        node.service_builder(iox2.ServiceName.new(f"{rig}/{suffix}"))
        .publish_subscribe(payload)
        .open()
    )
    return svc.subscriber_builder().create()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="rig")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new(f"rig_{a.rig}_")
    node = (
        iox2.NodeBuilder.new()
        .config(cfg)
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    try:
        tel = open_subscriber(node, a.rig, "telemetry", typed(rp.Telemetry, "rig.Telemetry.v3"))
        ev = open_subscriber(node, a.rig, "events", typed(rp.Event, "rig.Event.v3"))
    except Exception as e:  # iceoryx2 raises its own exception types per failure
        print(f"rig_telemetry: rigd is not running on rig {a.rig!r}: {e}", file=sys.stderr)
        return 2

    print("rig_telemetry: subscribed", file=sys.stderr, flush=True)
    received, gaps, first_seq, last_seq, stage = 0, 0, None, None, None
    events = []
    end = time.monotonic() + a.seconds
    while time.monotonic() < end:
        got = False
        while (s := tel.receive()) is not None:
            t = s.payload().contents
            if first_seq is None:
                first_seq = t.seq
            if last_seq is not None and t.seq > last_seq + 1:
                gaps += t.seq - last_seq - 1
            last_seq, stage = t.seq, t.stage
            received += 1
            got = True
        while (s := ev.receive()) is not None:
            e = s.payload().contents
            events.append(bytes(e.text).split(b"\0", 1)[0].decode("utf-8", "replace"))
            got = True
        if not got:
            time.sleep(0.0005)
    out = {
        "rig": a.rig,
        "received": received,
        "gaps": gaps,
        "first_seq": first_seq,
        "last_seq": last_seq,
        "stage": STAGES[stage] if stage is not None and stage < len(STAGES) else stage,
        "events": events,
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(f"rig {a.rig}: {received} telemetry samples, {gaps} missing, stage {out['stage']}")
        for e in events:
            print(f"  event: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
