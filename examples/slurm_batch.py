"""Track many videos on a SLURM cluster: dask-jobqueue starts the workers as SLURM jobs.

Not run in CI. The output folder, the videos and steptrack's Python environment must be
visible from every node (a shared filesystem). On the login node::

    pip install 'steptrack[batch]' dask-jobqueue
    python examples/slurm_batch.py manifest.csv --out /shared/tracks --jobs 8 \
        --processes 4 --threads 2 --queue cpu --walltime 04:00:00

Each SLURM job runs ``--processes`` worker processes; each process tracks one video at a
time with ``--threads`` onnxruntime threads, so a job asks for processes x threads CPUs.
The scheduler runs here, in this process: the workers connect to it, and ``--retries``
covers jobs that end (pre-empted, out of walltime) while tracking. Rerun with ``--resume``
to skip the videos already done.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import dask
from dask_jobqueue import SLURMCluster
from steptrack.batch.run import BatchOptions, run_batch
from steptrack.batch.videos import Entry, load_entries


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("manifest", help="manifest CSV, folder of videos or quoted glob")
    p.add_argument("--out", required=True, help="output folder (on a shared filesystem)")
    p.add_argument("--jobs", type=int, default=4, help="SLURM jobs to start")
    p.add_argument("--processes", type=int, default=4, help="worker processes per job")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime threads per process")
    p.add_argument("--memory", default="16GB", help="memory per job")
    p.add_argument("--queue", help="SLURM partition")
    p.add_argument("--account", help="SLURM account")
    p.add_argument("--walltime", default="02:00:00")
    p.add_argument("--init", choices=["auto"], help="for a folder: find the animals")
    p.add_argument("--targets", type=int, help="number of animals (--init auto)")
    p.add_argument("--retries", type=int, default=2)
    p.add_argument("--resume", action="store_true")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    entries = load_entries(args.manifest, Entry(Path(), init=args.init, targets=args.targets))
    # A video whose worker dies (its job ended) is rescheduled this many times; the
    # scheduler lives in this process, so the setting must be made before it starts.
    with dask.config.set({"distributed.scheduler.allowed-failures": args.retries}):
        cluster = SLURMCluster(
            cores=args.processes,  # one Dask thread per process: one video at a time
            processes=args.processes,
            job_cpu=args.processes * args.threads,  # the CPUs onnxruntime will use
            memory=args.memory,
            queue=args.queue,
            account=args.account,
            walltime=args.walltime,
            job_script_prologue=[f"export OMP_NUM_THREADS={args.threads}"],
        )
    with cluster:
        cluster.scale(jobs=args.jobs)
        logging.info("scheduler %s; job script:\n%s", cluster.scheduler_address,
                     cluster.job_script())  # fmt: skip
        options = BatchOptions(
            out_dir=Path(args.out),
            threads_per_worker=args.threads,
            scheduler=cluster.scheduler_address,
            resume=args.resume,
            retries=args.retries,
        )
        result = run_batch(entries, options)
    failed = result.count("failed")
    logging.info("%d videos, %d failed; see %s", len(result.rows), failed, result.summary)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
