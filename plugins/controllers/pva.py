"""The linear PVA + feedforward + dead-zone-compensation controller of thesis 4.2 (Ning and Bone's
structure, Fig. 4.2.1), driving the four 2-way valves as one 4-way valve (SISO, eq. 4.2.1).

Implemented form (per tick, e = y_d − y, v̂ and â from the observer 4.2.3):

    u_pva = Kp·e − Kv·v̂ − Ka·â + Kvff·v_d + Kaff·a_d          (Fig. 4.2.1)

i.e. position-error feedback, velocity and acceleration feedback on the *measured* (estimated)
states, and velocity and acceleration feedforward of the desired motion. (With the thesis's gains
Kv = Kvff = 15 V·s/m the velocity terms combine to Kv·(v_d − v̂).) Then the dead-zone
compensation 4.2.2, u = u_pva + DZC if u_pva ≥ 0, else u_pva − DZC, and the SISO valve mapping
4.2.1: u ≥ 0 → u1 = u4 = u, u2 = u3 = 0 (extend); u < 0 → u2 = u3 = −u, u1 = u4 = 0 (retract).
Every voltage is clamped to [0, max voltage] (0–5 V).
"""

from __future__ import annotations

from pydantic import Field

from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.profiles.quantities import Voltage, VoltPerMetre, VoltSecond2PerMetre, VoltSecondPerMetre
from pneumo_cli.profiles.schema import Strict


class PvaController:
    """PVA feedback + velocity/acceleration feedforward + dead-zone compensation (thesis 4.2, SISO).

    u_pva = kp·e − kv·v̂ − ka·â + kvff·v_d + kaff·a_d; u = u_pva ± dzc (4.2.2); the four valves as
    a 4-way valve (4.2.1), clamped to 0–5 V. Gains kp (V/m), kv, kvff (V·s/m), ka, kaff (V·s²/m),
    dzc (V).
    """

    api_version = 1

    class Gains(Strict):
        kp_V_per_m: VoltPerMetre = Field(alias="kp", ge=0, description="position gain Kp")
        kv_V_s_per_m: VoltSecondPerMetre = Field(alias="kv", ge=0, description="velocity feedback Kv")
        ka_V_s2_per_m: VoltSecond2PerMetre = Field(alias="ka", ge=0, description="acceleration feedback Ka")
        kvff_V_s_per_m: VoltSecondPerMetre = Field(0.0, alias="kvff", ge=0, description="velocity feedforward Kvff")
        kaff_V_s2_per_m: VoltSecond2PerMetre = Field(0.0, alias="kaff", ge=0, description="acceleration feedforward Kaff")
        dzc_V: Voltage = Field(0.0, alias="dzc", ge=0, description="dead-zone compensation of 4.2.2")

    class Settings(Strict):
        pass

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.kp = float(gains.kp_V_per_m)
        self.kv = float(gains.kv_V_s_per_m)
        self.ka = float(gains.ka_V_s2_per_m)
        self.kvff = float(gains.kvff_V_s_per_m)
        self.kaff = float(gains.kaff_V_s2_per_m)
        self.dzc = float(gains.dzc_V)
        self.umax = min(float(v.max_voltage_V) for v in system.valves.as_list)
        self.command = ValveCommand()
        self.u = 0.0  # the last virtual control u of 4.2.2 (diagnostics)

    def reset(self) -> None:
        self.u = 0.0

    def step(self, t, reference, estimate):
        u = (self.kp * (reference.y - estimate.y) - self.kv * estimate.v - self.ka * estimate.a
             + self.kvff * reference.v + self.kaff * reference.a)
        u = u + self.dzc if u >= 0.0 else u - self.dzc   # 4.2.2
        self.u = u
        cmd = self.command
        umax = self.umax
        if u >= 0.0:                                      # 4.2.1
            w = umax if u > umax else u
            cmd.u1 = w
            cmd.u4 = w
            cmd.u2 = 0.0
            cmd.u3 = 0.0
        else:
            w = -u
            w = umax if w > umax else w
            cmd.u1 = 0.0
            cmd.u4 = 0.0
            cmd.u2 = w
            cmd.u3 = w
        return cmd
