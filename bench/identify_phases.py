"""Where a warm 4-parameter `identify` spends its CPU time (issue 38.3), phase by phase.

    python bench/identify_phases.py [--fits 5]

The log and free set of ``bench/identify_bench.py`` (qube2 paper model, 8 s multisine at 1 kHz,
I0, I1, b1, fc0 and the input delay). One fit warms the process (the model graph, the step
library); then ``--fits`` fits run with the phases timed by wrapping their functions
(``time.process_time``, the wrappers' own cost is negligible): the step library's lookup
(`shooting.library`, its C source included), the linear least-squares start
(`initial.linear_guess`), the choice between it and the base (`initial.start_cost`), the C
calls over all shooting segments with and without sensitivities (`Problem.evaluate`), the
condensing (`Problem.condense`), and the rest (log checks, the step's small solves, the
uncertainty). Printed: CPU seconds per fit of each.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # as identify_bench.py: one BLAS thread


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fits", type=int, default=5)
    args = ap.parse_args()

    import identify_bench as bench

    from furutagen.identify import initial, shooting

    base, _, log = bench.make_log()
    bench.timed_identify(base, log, bench.FREE)          # warm: graph, library
    spent: dict[str, float] = {}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t0 = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                spent[name] = spent.get(name, 0.0) + time.process_time() - t0
        return wrapper

    shooting.library = timed("step library lookup", shooting.library)
    initial.linear_guess = timed("linear guess", initial.linear_guess)
    evaluate = shooting.Problem.evaluate

    def evaluate_by_kind(self, z, X, sensitivities=True):
        name = "evaluate, sensitivities" if sensitivities else "evaluate, trajectory only"
        return timed(name, evaluate)(self, z, X, sensitivities)

    shooting.Problem.evaluate = evaluate_by_kind
    shooting.Problem.condense = timed("condense", shooting.Problem.condense)
    t0 = time.process_time()
    for _ in range(args.fits):
        fit, _, _ = bench.timed_identify(base, log, bench.FREE)
    total = (time.process_time() - t0) / args.fits
    print(f"a warm fit: {total:.3f} CPU-s ({fit.iterations} Gauss-Newton iterations), per phase:")
    for name, s in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"  {name:28s} {s / args.fits:.4f} s  {100 * s / args.fits / total:5.1f} %")
    rest = total - sum(spent.values()) / args.fits
    print(f"  {'the rest':28s} {rest:.4f} s  {100 * rest / total:5.1f} %")


if __name__ == "__main__":
    main()
