"""The inverse-dynamics controller of thesis 4.3 (eqs. 4.3.11–4.3.35).

Per tick, with e = y_d − y, ė = v_d − v̂, ë = a_d − â (v̂, â from the observer 4.2.3):

1. position loop (4.3.11–4.3.13): S = ė + λ·e, F_pd = M·(a_d + λ·ė) + K_s·S + F̂f + F_l + P0·A_rod,
   F̂f the feedforward friction estimate 4.3.17 (:class:`~.common.FrictionFeedforward`);
2. desired pressures (4.3.18–4.3.21) from the ``pressure_split`` strategy (default mid-range);
3. pressure loops (4.3.22–4.3.29): ṁ_ad = (A_a·v̂/RT)·P_a + V_a/(κRT)·(Ṗ_ad + Λ_a·e_pa),
   ṁ_bd = −(A_b·v̂/RT)·P_b + V_b/(κRT)·(Ṗ_bd + Λ_b·e_pb), with the desired-pressure rates from
   the force rate (4.3.30–4.3.31). Erratum (docs/design.md): the derivative of 4.3.13 needs the desired
   *jerk*: dF_pd/dt = M·(j_d + λ·ë) + K_s·Ṡ + dF̂f/dt, Ṡ = ë + λ·ė;
4. distribution 4.3.32–4.3.35 and back-solve through each valve model (:class:`~.common.FlowDistributor`).

Derivatives: j_d is analytic (from the trajectory); ė and ë come from the estimates (v̂, â);
dF̂f/dt is analytic on the sliding branch of 4.3.17 and numeric on the stationary one (setting
``friction_rate``).
"""

from __future__ import annotations

from pydantic import Field

from pneumo_cli.profiles.quantities import Damping, Frequency
from pneumo_cli.profiles.schema import Strict
from pneumo_plugins.controllers.common import MisoController, ModelBasedSettings


class InverseDynamicsController(MisoController):
    """Inverse-dynamics position + pressure control (thesis 4.3), four valves back-solved (MISO).

    Gains: lambda (λ, 1/s) and ks (K_s, kg/s) of the position loop 4.3.12–4.3.13, lambda_a and
    lambda_b (Λ_a, Λ_b, 1/s) of the pressure loops 4.3.24 and 4.3.27. Settings: velocity_threshold
    (v_th of 4.3.17), pressure_split (mid-range 4.3.19, or mean-pressure with mean_pressure),
    friction_rate / friction_rate_cutoff (the friction derivative in 4.3.30).
    """

    api_version = 1

    class Gains(Strict):
        lambda_per_s: Frequency = Field(alias="lambda", gt=0, description="λ of 4.3.12")
        ks_kg_per_s: Damping = Field(alias="ks", gt=0, description="K_s of 4.3.13")
        lambda_a_per_s: Frequency = Field(alias="lambda_a", gt=0, description="Λ_a of 4.3.24")
        lambda_b_per_s: Frequency = Field(alias="lambda_b", gt=0, description="Λ_b of 4.3.27")

    class Settings(ModelBasedSettings):
        pass

    def __init__(self, system, gains, settings, valves, friction, dt):
        self._init_miso(system, settings, valves, friction, dt)
        self.lam = float(gains.lambda_per_s)
        self.ks = float(gains.ks_kg_per_s)
        self.lam_a = float(gains.lambda_a_per_s)
        self.lam_b = float(gains.lambda_b_per_s)

    def step(self, t, reference, estimate):
        y, v, a, pa, pb = estimate.y, estimate.v, estimate.a, estimate.pa, estimate.pb
        lam = self.lam
        ks = self.ks
        m = self.mass
        e = reference.y - y
        ed = reference.v - v
        edd = reference.a - a
        s = ed + lam * e
        # F̂f of 4.3.17 on F_ext = F_p − F_l − P0·A_rod, and its derivative.
        ff = self.friction
        f_ext = pa * self.area_a - pb * self.area_b - self.force_offset
        f_hat = ff.update(reference.v, reference.a, f_ext)
        force = m * (reference.a + lam * ed) + ks * s + f_hat + self.force_offset      # 4.3.13
        force_rate = m * (reference.j + lam * edd) + ks * (edd + lam * ed) + ff.derivative  # 4.3.30 (jerk)
        split = self.split
        split.desired(force, force_rate, y, v)
        pa_d = split.pa
        pb_d = split.pb
        inv_krt = self.inv_krt
        va = self.area_a * y + self.dead_a
        vb = self.ab_l_vb0 - self.area_b * y
        flow_a = self.aa_rt * v * pa + va * inv_krt * (split.dpa + self.lam_a * (pa_d - pa))   # 4.3.24
        flow_b = -self.ab_rt * v * pb + vb * inv_krt * (split.dpb + self.lam_b * (pb_d - pb))  # 4.3.27
        self.pa_d = pa_d
        self.pb_d = pb_d
        self.flow_a = flow_a
        self.flow_b = flow_b
        return self.distributor.distribute(flow_a, flow_b, pa, pb)
