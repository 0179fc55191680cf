"""Pacejka Magic Formula tyre (MF 5.2 structure, no camber, no shifts), combined slip.

The simulator's tyre, deliberately richer than the estimators' Dugoff axle model: load
sensitivity of friction and of cornering stiffness (degressive in Fz), a post-peak drop of the
lateral force, and the MF cosine weighting functions for combined slip. Slip conventions follow
ISO 8855 with the notes' sign check: positive slip angle alpha gives positive Fy (a left turn),
positive slip ratio kappa gives positive (driving) Fx.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class TyreParams:
    """Magic Formula coefficients; names follow Pacejka (2012), 'Tire and Vehicle Dynamics'.

    Values are plausible magnitudes for a 225/40 R18 (front) and 255/35 R18 (rear) summer tyre
    on dry asphalt: peak lateral force at about 6 to 7 deg slip angle, peak longitudinal force
    at about 11 % slip, cornering stiffness about 16-22 times the nominal load per radian. They
    are not a fitted property file of a real tyre.
    """

    fz0: float = 4800.0  # N, nominal load (<= m g / 4 keeps total friction <= mu m g)
    # pure longitudinal
    pcx1: float = 1.65
    pdx1: float = 1.0  # peak friction at fz0 relative to the road's mu
    pdx2: float = -0.07  # friction falls with load
    pkx1: float = 21.0  # slip stiffness / Fz at fz0
    pkx2: float = -2.0
    pex1: float = 0.1
    # pure lateral
    pcy1: float = 1.35
    pdy1: float = 1.0
    pdy2: float = -0.08
    pky1: float = 16.0  # cornering stiffness / fz0 at its maximum
    pky2: float = 1.8  # load (in fz0) at which the cornering stiffness peaks
    pey1: float = -0.8  # negative: force drops after the peak (sliding ratio sin(C pi/2))
    # combined slip weighting
    rbx1: float = 13.0
    rbx2: float = 9.7
    rcx1: float = 1.0
    rby1: float = 10.6
    rby2: float = 7.8
    rcy1: float = 1.06

    def pack(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)

    def cornering_stiffness(self, fz: float) -> float:
        """dFy/dalpha at alpha = kappa = 0 (N/rad) for vertical load fz."""
        return self.pky1 * self.fz0 * math.sin(2.0 * math.atan(fz / (self.pky2 * self.fz0)))


FRONT_TYRE = TyreParams()
# wider rear tyre (staggered fitment): stiffer in cornering, the main source of understeer here
REAR_TYRE = TyreParams(pky1=22.0, pky2=1.9)

# indices into TyreParams.pack()
(
    FZ0,
    PCX1,
    PDX1,
    PDX2,
    PKX1,
    PKX2,
    PEX1,
    PCY1,
    PDY1,
    PDY2,
    PKY1,
    PKY2,
    PEY1,
    RBX1,
    RBX2,
    RCX1,
    RBY1,
    RBY2,
    RCY1,
) = range(19)


@njit(cache=True)
def magic_formula(
    kappa: float, alpha: float, fz: float, mu: float, tp: np.ndarray
) -> tuple[float, float]:
    """Combined-slip forces (Fx, Fy) in the wheel frame, N; zero when the wheel is off the road."""
    if fz <= 1.0:
        return 0.0, 0.0
    fz0 = tp[FZ0]
    dfz = (fz - fz0) / fz0
    # pure longitudinal slip
    cx = tp[PCX1]
    dx = mu * (tp[PDX1] + tp[PDX2] * dfz) * fz
    kx = fz * (tp[PKX1] + tp[PKX2] * dfz)
    bx = kx / (cx * dx)
    ex = tp[PEX1]
    bk = bx * kappa
    fx0 = dx * math.sin(cx * math.atan(bk - ex * (bk - math.atan(bk))))
    # pure lateral slip
    cy = tp[PCY1]
    dy = mu * (tp[PDY1] + tp[PDY2] * dfz) * fz
    zk = fz / (tp[PKY2] * fz0)
    ky = tp[PKY1] * fz0 * 2.0 * zk / (1.0 + zk * zk)  # = sin(2 atan(zk)), without the trig
    by = ky / (cy * dy)
    ey = tp[PEY1]
    ba = by * alpha
    fy0 = dy * math.sin(cy * math.atan(ba - ey * (ba - math.atan(ba))))
    # combined slip: cosine weighting (Pacejka 2012, section 4.3.2, without shifts)
    bxa = tp[RBX1] / math.sqrt(1.0 + (tp[RBX2] * kappa) ** 2)  # = cos(atan(.))
    gxa = math.cos(tp[RCX1] * math.atan(bxa * alpha))
    byk = tp[RBY1] / math.sqrt(1.0 + (tp[RBY2] * alpha) ** 2)
    gyk = math.cos(tp[RCY1] * math.atan(byk * kappa))
    return gxa * fx0, gyk * fy0
