"""Quickstart: load the paper's Example 1, run it, and plot z1 inside the funnel.

    python python/examples/quickstart.py [SCENARIO.toml] [--out FIGURE.png]

Without matplotlib the run is still made and summarised; the figure is skipped with a message.
"""

import argparse
import pathlib
import sys

import ftafc

HERE = pathlib.Path(__file__).resolve().parent
DEFAULT = HERE.parent.parent / "examples" / "paper-example-1.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(DEFAULT))
    ap.add_argument("--out", default="quickstart-z1.png", help="where to write the figure")
    args = ap.parse_args()

    scn = ftafc.load(args.scenario)
    res = scn.simulate()
    s = res.summary
    print(f"{scn.name}: {res.status}, funnel held: {s['funnel_held']}, "
          f"max |z1| after T0 = {s['T0']:.3f} s: {s['max_abs_z1_after_T0']:.3g} "
          f"(mu_t0 = {s['mu_t0']}), max |u| = {s['max_abs_u']:.4g}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: skipping the figure (pip install matplotlib)")
        return 0

    z1 = res["z1"]
    fig, (ax, ax_log) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax.plot(res.t, z1, label="$z_1 = x_1 - y_d$")
    ax.plot(res.t, res.mu, "k--", lw=1, label=r"$\pm\mu(t)$")
    ax.plot(res.t, -res.mu, "k--", lw=1)
    ax.axvline(s["T0"], color="grey", ls=":", label="$T_0$")
    ax.set_ylabel("$z_1$")
    ax.legend(loc="upper right")
    # After T0, |z1| is far inside the funnel: a log axis shows it.
    ax_log.semilogy(res.t, abs(z1) + 1e-300, label="$|z_1|$")
    ax_log.semilogy(res.t, res.mu, "k--", lw=1, label=r"$\mu(t)$")
    ax_log.axvline(s["T0"], color="grey", ls=":")
    ax_log.set_xlabel("t (s)")
    ax_log.set_ylabel("$|z_1|$")
    ax_log.legend(loc="upper right")
    fig.suptitle(f"{scn.name}: tracking error inside the funnel")
    fig.tight_layout()
    fig.savefig(args.out, dpi=150)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
