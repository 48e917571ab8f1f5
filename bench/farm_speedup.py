"""Two Dask worker processes against one process, same bake (warm cluster: imports and the
worker's scene cache filled by a first bake).

    python bench/farm_speedup.py STAGE [--samples S] [--workers N]

Prints the wall seconds of the tracing (BakeResult.trace_seconds) of: one process with one
thread, one process with `workers` threads, and a LocalCluster of `workers` single-threaded
processes (best of two runs each), and the ratios.
"""

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import usdlightvol


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("stage")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "in.usda"
        shutil.copy(a.stage, src)
        out = str(Path(d) / "out.usda")
        cluster = LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        try:

            def best(**kw):
                return min(
                    usdlightvol.bake(
                        str(src), output=out, samples=a.samples, force=True, probes=False, **kw
                    ).trace_seconds
                    for _ in range(2)
                )

            usdlightvol.bake(str(src), output=out, samples=a.samples, force=True, scheduler=client)  # warm up
            one = best(threads=1)
            threads = best(threads=a.workers)
            farm = best(scheduler=client)
        finally:
            client.close()
            cluster.close()
    print(
        json.dumps(
            {
                "samples": a.samples,
                "one_process_1_thread_s": round(one, 2),
                f"one_process_{a.workers}_threads_s": round(threads, 2),
                f"dask_{a.workers}_workers_s": round(farm, 2),
                "speedup_dask_vs_1_thread": round(one / farm, 2),
                "speedup_dask_vs_threads": round(threads / farm, 2),
            }
        )
    )


if __name__ == "__main__":
    main()
