"""Time of one velocity query, with and without the VAE (paper Table time_comp).

Issue targets on this CPU: one decoded query of a latent skill, including the encoding
u = Φ⁻¹(x) and the decoder's Jacobian-vector product, ≤ 1 ms for 8-D and ≤ 6 ms for 44-D
(the paper: 20.2 ms and 121 ms per integration step). The measurement is
``ncds_drake.experiments.timing`` (also ``ncds-drake experiment latent-timing``).
Run: python benchmarks/bench_latent.py
"""

import argparse

from _common import write_report

from ncds_drake.experiments.registry import timing_table
from ncds_drake.experiments.task import Task
from ncds_drake.experiments.timing import CASES, time_task


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=300)
    a = p.parse_args()
    results = [time_task(Task(spec, "timing", latent_dim=d), a.repeats) for d, spec in CASES]
    write_report("latent", "Latent NCDS: time of one velocity query", timing_table(results), results)


if __name__ == "__main__":
    main()
