"""§7.1, compensation of flexibilities: rigid Slotine–Li vs the flexible controller (4)–(5).

For K = 200, 2000 and 5000 N·m/rad, runs both controllers headless on the paper's task and prints
the tip tracking error from the second round on (max and RMS: all phases, free phases, and free +
constrained phases, where q_d is not deformed on purpose), the ratio rigid / flexible, and
writes the x/y figures (Figs. 4, 5, 7) under bench/out/.

    .venv/bin/python bench/rigid_vs_flexible.py [--duration 30]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from flexjoint_common.config import default_config_path
from flexjoint_common.overrides import apply_overrides
from flexjoint_control.headless.runner import PHASES, load_run_config, simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("bench/out"))
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.mkdir(parents=True, exist_ok=True)
    base = default_config_path()
    print(f"{'K':>6} {'law':>9} {'max err':>10} {'rms err':>10} {'free max':>10} "
          f"{'free rms':>10} {'f+c max':>10} {'f+c rms':>10} {'max |U|':>8}")
    for K in (200.0, 2000.0, 5000.0):
        cfg = load_run_config(apply_overrides(base, [f"arm.stiffness=[{K}, {K}]"]))
        rows = {}
        fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for law in ("flexible", "rigid"):
            r = simulate(cfg, args.duration, law=law)
            err = np.linalg.norm(r.tip - r.p_d, axis=1)
            sel = r.t >= 10.5  # from the second round on: the initial transient excluded
            free = sel & (r.phase == PHASES.index("free"))
            # tracking phases: free and constrained (the transitions and the take-off deform
            # q_d on purpose: the approach aims below the surface, (7)–(9), (19))
            track = free | (sel & (r.phase == PHASES.index("constrained")))
            rows[law] = tuple(f(err[m]) for m in (sel, free, track) for f in (
                np.max, lambda e: np.sqrt(np.mean(e ** 2))))
            print(f"{K:6.0f} {law:>9} " + " ".join(f"{x:10.2e}" for x in rows[law])
                  + f" {np.abs(r.U_cmd).max():8.1f}")
            for i, lab in enumerate("xy"):
                axs[i].plot(r.t, r.tip[:, i], lw=0.7, label=f"{lab} ({law})")
        for i, lab in enumerate("xy"):
            axs[i].plot(r.t, r.p_d[:, i], "k--", lw=0.6, label=f"{lab}_d")
            axs[i].set_ylabel(f"{lab} [m]")
            axs[i].legend(fontsize=7, loc="upper right")
        axs[1].set_xlabel("t [s]")
        axs[0].set_title(f"§7.1: tip coordinates, K = {K:.0f} N m/rad")
        fig.tight_layout()
        fig.savefig(args.out / f"sec71_K{K:.0f}.png", dpi=110)
        plt.close(fig)
        ratio = [rows["rigid"][i] / rows["flexible"][i] for i in range(6)]
        print(f"{K:6.0f} {'ratio':>9} " + " ".join(f"{x:10.1f}" for x in ratio))
    print(f"figures: {args.out}/sec71_K*.png")


if __name__ == "__main__":
    main()
