#!/usr/bin/env python3
"""Reads a running plant's blackboards on this host with PyPI `iceoryx2` (zero-copy shared
memory, no gateway involved) and prints what it saw.

    python3 examples/python/iox2_read.py --prefix steerplant --duration 2

With --out FILE it also writes every distinct EPAS state (step, SWA, torsion-bar torque) and
driver command it read as JSON, which tools/tests/zenoh_python.rs checks.
"""

import argparse
import json
import time

import steerplant_bus as bus


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="steerplant", help="the plant's bus prefix")
    ap.add_argument("--duration", type=float, default=2.0, help="seconds to read")
    ap.add_argument("--out", help="write what was read here (JSON)")
    a = ap.parse_args()

    node = bus.open_node()
    topics = {t: bus.Topic(node, a.prefix, t) for t in bus.TOPICS}
    epas, commands, last = [], [], {}
    seen = {t: 0 for t in topics}
    end = time.monotonic() + a.duration
    while time.monotonic() < end:
        for name, topic in topics.items():
            v = topic.read()
            if v.seq == 0 or v.seq == seen[name]:
                continue
            seen[name] = v.seq
            last[name] = v
            if name == "epas_state":
                epas.append([v.step, v.swa, v.torsion_bar_torque])
            elif name == "driver_command":
                commands.append([v.seq, v.steering_torque, v.link_lost])
        time.sleep(0.0005)

    st = last.get("plant_status")
    print(
        f"iceoryx2 `{a.prefix}`: {len(epas)} EPAS states, {len(commands)} driver commands"
        + (f", plant status mode {st.mode} faults {st.fault_bits:#x} ticks {st.epas_ticks}" if st else "")
    )
    if "epas_state" in last:
        e = last["epas_state"]
        print(f"  newest EPAS step {e.step}: SWA {e.swa:+.4f} rad, torsion bar {e.torsion_bar_torque:+.3f} N m")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(
                {
                    "epas": epas,
                    "driver_commands": commands,
                    "status_mode": st.mode if st else None,
                    "payload_sizes": {t: bus.ctypes.sizeof(p) for t, p in bus.TOPICS.items()},
                },
                f,
            )


if __name__ == "__main__":
    main()
