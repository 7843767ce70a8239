"""Array layouts shared by the kernel and the code that fills its arrays (no numba here)."""

# --- valve models ------------------------------------------------------------------------------
BIPOLYNOMIAL, SECTIONAL, NOZZLE, ISO6358, IDEAL = 1, 2, 3, 4, 5
# every valve row: the common part
V_DZ, V_UMAX, V_CAP, V_PS, V_P0, V_CHARGING = 0, 1, 2, 3, 4, 5
# bipolynomial: a..i at 6..14
# sectional
S_PF1, S_PF0, S_L3, S_L2, S_L1, S_L0, S_H1, S_H0, S_BREAK, S_U1TOP = 6, 7, 8, 9, 10, 11, 12, 13, 14, 15
# opening valves (nozzle, iso6358)
O_SPAN, O_INV_SPAN, O_EXP, O_LINEAR, O_INV_EXP, O_SCALE = 6, 7, 8, 9, 10, 11
N_INV_K, N_CRIT, N_CHOKED, N_SUBSONIC = 12, 13, 14, 15
I_GAIN, I_B, I_INV_1MB, I_LAM, I_LAM_SLOPE = 12, 13, 14, 15, 16
# ideal
D_GAIN, D_INV_GAIN = 6, 7
VALVE_WIDTH = 20
BISECTION_STEPS = 48

# --- configuration vector ----------------------------------------------------------------------
(C_AREA_A, C_AREA_B, C_AREA_ROD, C_STROKE, C_DEAD_A, C_DEAD_B, C_KAPPA, C_KRT, C_P0ROD, C_LOAD, C_INV_MASS,
 C_BREAKAWAY, C_STICK_V, C_DYNAMIC, C_FC, C_EXCESS, C_INV_VS, C_FV, C_SIGMA0, C_SIGMA1,
 C_INTEGRATOR, C_STEPS, C_H,
 C_BY_OFF, C_BY_GAIN, C_BPA_OFF, C_BPA_GAIN, C_BPB_OFF, C_BPB_GAIN,
 C_SENSORS, C_NSEC, C_CY_GAIN, C_CY_OFF, C_CPA_GAIN, C_CPA_OFF, C_CPB_GAIN, C_CPB_OFF, C_OBS_ALPHA, C_OBS_INV_DT,
 C_TONE0, C_TONE1, C_TONE2, C_STEP0, C_STEP1, C_STEP2, C_LSB,
 C_PERIOD, C_UMAX, C_YMIN, C_YMAX, C_PMAX,
 C_TRAJ, C_T0, C_T1, C_T2, C_T3, C_T4,
 C_CTRL) = range(58)
# controller parameters start here
C_K = 58
# the executor's per-valve clamps and plausibility bounds (after the controller's block)
(C_UMAX1, C_UMAX2, C_UMAX3, C_UMAX4, C_PY_LOW, C_PY_HIGH, C_PP_LOW, C_PP_HIGH, C_RAIL, C_RAIL_TICKS) = range(C_K + 40, C_K + 50)
# the simulator's rig effects (pneumo_cli/rig.py RigParameters; C_RIG 0: none, the model's plant)
(C_RIG, C_RIG_LATENCY, C_RIG_LSB, C_RIG_ORDER, C_RIG_LAG, C_RIG_RATE, C_RIG_LEAK_A, C_RIG_LEAK_B, C_RIG_LEAK_AB,
 C_RIG_PER_SUBSTEP, C_RIG_P0) = (C_K + 50, C_K + 51, C_K + 52, C_K + 53, C_K + 54, C_K + 60, C_K + 61, C_K + 62,
                                  C_K + 63, C_K + 64, C_K + 65)  # C_RIG_LAG: six slots
CONFIG_WIDTH = C_K + 66

INTEGRATOR_RK4, INTEGRATOR_RK2, INTEGRATOR_EULER, INTEGRATOR_RK2_GENERIC = 0, 1, 2, 3  # the last: Plant.generic_only
SENSORS_IDEAL, SENSORS_OBSERVER, SENSORS_FULL = 0, 1, 2
TRAJ_STEP, TRAJ_RAMP, TRAJ_SINE, TRAJ_HOLD = 0, 1, 2, 3
CTRL_CLIPPED_SINE, CTRL_VALVE_STEP, CTRL_PVA, CTRL_INVERSE_DYNAMICS, CTRL_BACKSTEPPING = 0, 1, 2, 3, 4
# a third-party controller's compiled step (pneumo_cli/fast/steps.py), writing voltages or chamber flows
CTRL_COMPILED_VOLTAGES, CTRL_COMPILED_FLOWS = 5, 6
# open loop: amplitude, omega, offset, umax | valve, voltage, step_at
# pva: kp, kv, ka, kvff, kaff, dzc, umax
# model-based (both): the MISO block, then the controller's gains
(K_MASS, K_FORCE_OFFSET, K_AREA_A, K_AREA_B, K_AA_RT, K_AB_RT, K_INV_KRT, K_DEAD_A, K_AB_L_VB0,
 K_VTH, K_FS, K_FF_OFFSET, K_FC, K_EXCESS, K_FV, K_INV_VS, K_RATE_MODE, K_RATE_INV_DT, K_RATE_ALPHA, K_RATE_BETA,
 K_PA0, K_PB0, K_GA, K_GB,
 K_CLOSED1, K_CLOSED2, K_CLOSED3, K_CLOSED4, K_UMAX1, K_UMAX2, K_UMAX3, K_UMAX4,
 K_G1, K_G2, K_G3, K_G4, K_G5, K_G6) = range(C_K, C_K + 38)
RATE_NUMERIC, RATE_SLIDING, RATE_OFF = 0, 1, 2

# --- state vector ------------------------------------------------------------------------------
(S_Y, S_V, S_PA, S_PB, S_Z, S_MODE, S_U1, S_U2, S_U3, S_U4,
 S_STARTED, S_VEL_PREV, S_VEL_VALUE, S_ACC_PREV, S_ACC_VALUE,
 S_PHASE0, S_PHASE1, S_PHASE2, S_READS,
 S_FF_BRANCH, S_FF_DERIV, S_RATE_PREV, S_RATE_RATE, S_RATE_PRIMED, S_PINNED,
 S_STEP_RAISED) = range(26)  # the last: a third-party compiled step raised (pneumo_cli/fast/steps.py)
# the rig effects' state (pneumo_cli/rig.py RigState): effective voltages, their rates, the command queue
S_RIG_UE, S_RIG_UED, S_RIG_QUEUE = 26, 30, 34
RIG_QUEUE_WIDTH = 32  # 4 voltages × rig.MAX_LATENCY_TICKS
STATE_WIDTH = 66
HELD_WIDTH = 8  # per plant valve: u, active, m0, m1, m2, s0, s1, s2

# --- stop codes --------------------------------------------------------------------------------
(RUNNING, STOP_COMMAND, STOP_ESTIMATE, STOP_POSITION, STOP_PRESSURE, STOP_IMPLAUSIBLE_Y, STOP_IMPLAUSIBLE_P, STOP_RAIL,
 STOP_STEP_RAISED) = range(9)
NCOLS = 24
