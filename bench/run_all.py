"""Run every benchmark in bench/ (each writes bench/results/NAME.{json,md}),
then quote each result in the documentation's benchmarks page (docs/benchmarks.md)."""

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = ["bench_robot.py", "bench_rnnpb.py", "bench_generator.py", "bench_act.py", "bench_coordinator.py",
           "bench_voice.py", "bench_realtime.py", "bench_dxl_bus.py", "bench_dxl_latency.py"]

if __name__ == "__main__":
    failed = []
    for name in BENCHES:
        print(f"== {name}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name)], cwd=HERE.parent).returncode != 0:
            failed.append(name)
    subprocess.run([sys.executable, str(HERE / "update_readme.py")], cwd=HERE.parent, check=True)
    if failed:
        raise SystemExit(f"failed: {', '.join(failed)}")
