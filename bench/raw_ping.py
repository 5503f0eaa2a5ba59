"""Raw zenoh-python one-way latency between two processes, for comparison.

`python bench/raw_ping.py sub ENDPOINT N` prints one latency per line (µs,
receive time − the stamp in the payload); `... pub ENDPOINT N RATE` sends N
stamped samples at RATE Hz. Same QoS as palro's joint targets.
"""

import json
import struct
import sys
import threading
import time

import zenoh

role, endpoint, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")

with zenoh.open(conf) as session:
    if role == "sub":
        got = []
        done = threading.Event()

        def cb(sample):
            got.append((time.time_ns() - struct.unpack("<Q", sample.payload.to_bytes()[:8])[0]) / 1e3)
            if len(got) >= n:
                done.set()

        sub = session.declare_subscriber("bench/raw", cb)
        print("ready", flush=True)
        done.wait(120)
        sub.undeclare()
        print("\n".join(f"{v:.1f}" for v in got), flush=True)
    else:
        rate = float(sys.argv[4])
        pub = session.declare_publisher("bench/raw", priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.DROP, express=True)
        # The same size as a 20-joint JointTarget (~190 bytes).
        pad = bytes(184)
        t0 = time.monotonic()
        for i in range(n):
            while time.monotonic() < t0 + i / rate:
                time.sleep(0.0002)
            pub.put(struct.pack("<Q", time.time_ns()) + pad)
        time.sleep(0.5)
