"""Split a flight's tracking error into the mission's own frequencies and
the rest.

Usage: mission_lines.py [--omega RAD_S] LOG.csv [LOG.csv ...]

For each `log.csv` of `quadapt fly` (or `quadapt sim`), resampled to a
uniform 30 Hz grid over a whole number of the mission's periods: the rms
of e (x + y + z, m) on the mission's lines (k x omega for k = 1..4,
within 0.025 Hz: the reference's own frequencies, where its tracking
error falls, with the share of any disturbance that falls there too),
elsewhere below 0.7 Hz (the law's answer to everything else: the
autopilot's estimate moving, wind, the adaptation's own transients) and
above 0.7 Hz (noise); and, where the log has the
simulator's truth, the same split of the estimate's own distance from the
truth. The figure-eight of config/missions flies omega 1 rad/s: x at
omega, y at 2 omega. Needs numpy (the test environment's
target/py-venv has it, with MAVProxy).
"""

import argparse
import csv

import numpy as np

RATE_HZ = 30.0
LINE_HALF_WIDTH_HZ = 0.025
SPLIT_HZ = 0.7


def split(x, omega):
    """Mean squares of `x` on the lines, elsewhere below SPLIT_HZ, above it."""
    spectrum = np.fft.rfft(x - x.mean())
    f = np.fft.rfftfreq(len(x), 1.0 / RATE_HZ)
    on = np.zeros_like(f, dtype=bool)
    for k in range(1, 5):
        on |= np.abs(f - k * omega / (2 * np.pi)) < LINE_HALF_WIDTH_HZ

    def mean_square(mask):
        kept = np.where(mask, spectrum, 0)
        return np.mean(np.fft.irfft(kept, len(x)) ** 2)

    return np.array([mean_square(on), mean_square(~on & (f < SPLIT_HZ)), mean_square(~on & (f >= SPLIT_HZ))])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--omega", type=float, default=1.0, help="the mission's rate, rad/s")
    ap.add_argument("logs", nargs="+")
    args = ap.parse_args()
    print("log | e on the lines, elsewhere below 0.7 Hz, above (m) | estimate off the truth, the same split (m)")
    for path in args.logs:
        rows = [r for r in csv.DictReader(open(path)) if r.get("x", "") != ""]
        if len(rows) < 2:
            print(f"{path} | too short")
            continue
        t_log = np.array([float(r["t"]) for r in rows])
        # A whole number of the mission's periods, so that its lines fall
        # on the transform's own frequencies instead of leaking off them.
        period_s = 2 * np.pi / args.omega
        periods = max(1, int((t_log[-1] - t_log[0]) / period_s))
        t = t_log[0] + np.arange(int(round(periods * period_s * RATE_HZ))) / RATE_HZ

        def column(key):
            return np.interp(t, t_log, np.array([float(r[key]) for r in rows]))

        e = sum(split(column(a) - column(a + "_d"), args.omega) for a in "xyz")
        line = f"{path} | " + " ".join(f"{v:.3f}" for v in np.sqrt(e))
        if all(r.get("x_true", "") != "" for r in rows):
            n = sum(split(column(a) - column(a + "_true"), args.omega) for a in "xyz")
            line += " | " + " ".join(f"{v:.3f}" for v in np.sqrt(n))
        else:
            line += " | no truth"
        print(line)


if __name__ == "__main__":
    main()
