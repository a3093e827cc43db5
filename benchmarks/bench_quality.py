"""The fit-quality verdict and the convention detective: what they add to a calibration.

Run: ``python -m benchmarks.bench_quality``.

* verdict: :func:`hexcal.quality.assess` of a fitted 40-pose and 1000-pose campaign (every
  calibration pays it);
* detective: :func:`hexcal.conventions.detect` on the same campaigns with w-first quaternions read
  as w-last (paid only when the verdict is not ok; at most 200 poses are refitted per alternative).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from hexcal.conventions import detect
from hexcal.frames import make_transform
from hexcal.identification import Calibrator
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.quality import assess
from hexcal.workspace import Box
from hexcal.simulation import simulate_campaign

from benchmarks import best_of

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)
MM = Units("mm", "deg", "xyz")


def main() -> None:
    print(f"{'poses':>6} {'fit [s]':>9} {'verdict [ms]':>13} {'w-first fit [s]':>16} {'detective [s]':>14}  finding")
    for n in (40, 1000):
        camp = simulate_campaign(docking_simulator(), np.random.default_rng(7), n_poses=n, sigma_position=SIGMA_P,
                                 sigma_orientation=SIGMA_O, box=Box(0.2, np.radians(8.0)))

        def make():
            return Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)

        t_fit, cal = best_of(lambda: make().fit(camp.nominal, camp.measurements), 3)
        t_verdict, _ = best_of(lambda: assess(cal, MM), 20)
        d = camp.measurements
        q = np.roll(Rotation.from_matrix(d.poses[:, :3, :3]).as_quat(), 1, axis=1)
        bad = replace(d, poses=make_transform(Rotation.from_quat(q).as_matrix(), d.poses[:, :3, 3]))
        t_bad, wrong = best_of(lambda: make().fit(camp.nominal, bad), 1)
        t_detect, found = best_of(lambda: detect(wrong, bad, make, camp.nominal, MM, orientation="quaternion",
                                                 quaternion="xyzw"), 3)
        print(f"{n:>6} {t_fit:>9.3f} {t_verdict * 1e3:>13.2f} {t_bad:>16.3f} {t_detect:>14.3f}  {found[0].change}")


if __name__ == "__main__":
    main()
