"""The backstepping controller of thesis 4.4 (eqs. 4.4.5–4.4.28).

States x1 = y, x2 = ẏ, x3 = P_a, x4 = P_b; the chamber flows x5, x6 are the virtual inputs.
Per tick, with the estimates y, v̂, â, P_a, P_b:

    z1 = y_d − y                                   (4.4.5)
    ż1 = v_d − v̂                                   (4.4.6)
    z2 = α1 − v̂,  α1 = k1·z1 + v_d                 (4.4.7–4.4.8), i.e. z2 = k1·z1 + ż1
    β  = a_d + k1·ż1 + (γ1/γ2)·z1 + k2·z2          (4.4.13)
    F_d = α2·A_a − α3·A_b = M·β + F̂f + F_l + P0·A_rod     (4.4.12, F̂f of 4.3.17 — erratum: not "4.3.19")
    (α2, α3) from the pressure split (4.4.18–4.4.20 for the default mid-range)
    z3 = α2 − P_a, z4 = α3 − P_b                    (4.4.14–4.4.15)
    α4 = V_a/(κRT)·(k3·z3 + γ2·z2·A_a/(γ3·M) + α̇2) + (A_a/RT)·v̂·P_a      (4.4.25)
    α5 = V_b/(κRT)·(k4·z4 − γ2·z2·A_b/(γ3·M) + α̇3) − (A_b/RT)·v̂·P_b      (4.4.26)

where α̇2, α̇3 are the split's pressure rates for dF_d/dt = M·β̇ + dF̂f/dt; for mid-range
α̇2 = −α̇3 = (M·β̇ + dF̂f/dt)/(A_a + A_b) as in 4.4.22–4.4.23. α4, α5 are the desired chamber flows,
distributed over the four valves and back-solved (4.3.32–4.3.35, 3.4.3).

The derivatives in β̇ = j_d + k1·z̈1 + (γ1/γ2)·ż1 + k2·ż2:

* j_d (desired jerk) — analytic, from the trajectory;
* ż1 = v_d − v̂ — from the velocity estimate (observer 4.2.3);
* z̈1 = a_d − â — from the acceleration estimate (observer 4.2.3 applied to v̂), not from the model;
* ż2 = k1·ż1 + z̈1 — analytic in ż1, z̈1;
* dF̂f/dt — analytic on the sliding branch of 4.3.17 (∂F/∂v at v_d times a_d), a backward
  difference on the stationary branch (setting ``friction_rate``, see
  :class:`~.common.FrictionFeedforward`).

No derivative is taken numerically apart from that friction term.
"""

from __future__ import annotations

from pydantic import Field

from pneumo_cli.profiles.quantities import Frequency, Number
from pneumo_plugins.controllers.common import MisoController, ModelBasedSettings
from pneumo_cli.profiles.schema import Strict


class BacksteppingController(MisoController):
    """Backstepping position/pressure control (thesis 4.4), four valves back-solved (MISO).

    Gains k1, k2 (1/s: position and velocity errors z1, z2), k3, k4 (1/s: pressure errors z3, z4).
    Settings as inverse-dynamics (velocity_threshold, pressure_split, friction_rate) plus the
    Lyapunov weights gamma1 (kg/s²), gamma2 (kg), gamma3 (m²/(kg·s²)), all 1 in the thesis.
    """

    api_version = 1

    class Gains(Strict):
        k1_per_s: Frequency = Field(alias="k1", gt=0, description="k1 of 4.4.7")
        k2_per_s: Frequency = Field(alias="k2", gt=0, description="k2 of 4.4.13")
        k3_per_s: Frequency = Field(alias="k3", gt=0, description="k3 of 4.4.25")
        k4_per_s: Frequency = Field(alias="k4", gt=0, description="k4 of 4.4.26")

    class Settings(ModelBasedSettings):
        gamma1: Number = Field(1.0, alias="gamma1", gt=0, description="γ1 of V1 (kg/s², SI value)")
        gamma2: Number = Field(1.0, alias="gamma2", gt=0, description="γ2 of V2 (kg, SI value)")
        gamma3: Number = Field(1.0, alias="gamma3", gt=0, description="γ3 of V3 (m²/(kg·s²), SI value)")

    def __init__(self, system, gains, settings, valves, friction, dt):
        c = self._init_miso(system, settings, valves, friction, dt)
        self.k1 = float(gains.k1_per_s)
        self.k2 = float(gains.k2_per_s)
        self.k3 = float(gains.k3_per_s)
        self.k4 = float(gains.k4_per_s)
        self.g12 = float(settings.gamma1) / float(settings.gamma2)         # γ1/γ2
        cross = float(settings.gamma2) / (float(settings.gamma3) * c.mass)  # γ2/(γ3·M)
        self.cross_a = cross * c.area_a
        self.cross_b = cross * c.area_b

    def step(self, t, reference, estimate):
        y, v, a, pa, pb = estimate.y, estimate.v, estimate.a, estimate.pa, estimate.pb
        k1 = self.k1
        k2 = self.k2
        g12 = self.g12
        m = self.mass
        v_d = reference.v
        a_d = reference.a
        z1 = reference.y - y
        z1d = v_d - v                  # ż1
        z1dd = a_d - a                 # z̈1
        z2 = k1 * z1 + z1d             # α1 − x2
        z2d = k1 * z1d + z1dd          # ż2
        beta = a_d + k1 * z1d + g12 * z1 + k2 * z2                       # 4.4.13
        beta_d = reference.j + k1 * z1dd + g12 * z1d + k2 * z2d          # β̇
        ff = self.friction
        f_ext = pa * self.area_a - pb * self.area_b - self.force_offset
        f_hat = ff.update(v_d, a_d, f_ext)
        split = self.split
        split.desired(m * beta + f_hat + self.force_offset, m * beta_d + ff.derivative, y, v)  # 4.4.12
        pa_d = split.pa
        pb_d = split.pb
        inv_krt = self.inv_krt
        va = self.area_a * y + self.dead_a
        vb = self.ab_l_vb0 - self.area_b * y
        flow_a = va * inv_krt * (self.k3 * (pa_d - pa) + self.cross_a * z2 + split.dpa) + self.aa_rt * v * pa  # 4.4.25
        flow_b = vb * inv_krt * (self.k4 * (pb_d - pb) - self.cross_b * z2 + split.dpb) - self.ab_rt * v * pb  # 4.4.26
        self.pa_d = pa_d
        self.pb_d = pb_d
        self.flow_a = flow_a
        self.flow_b = flow_b
        return self.distributor.distribute(flow_a, flow_b, pa, pb)
