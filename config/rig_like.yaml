# A rig-like plant: the effects a test rig of the paper's sizes (Table I: A = 5.058 cm^2, Ps = 210 bar,
# m = 0.5 kg, a 294 N pendulum load, 10 mA valve current) adds to the ideal model (7), at plausible values.
# The plant's only (plant_node): the DOB and the controller keep the model of config/eha.yaml.
#   ./eha.sh cases --params config/rig_like.yaml      (also run, robustness; the rig emulator's default plant)
# Each effect's equation, units and typical range with its source: docs/design.md "Rig effects".
plant_node:
  ros__parameters:
    # --- servo valve (paper (1) is instantaneous and unlimited) ---
    # The paper's flow gain gamma*kv gives 13 mm/s of no-load piston speed per mA, 4.1 L/min at 10 mA and 210 bar
    # across the valve (2.4 L/min at the rated 70 bar): a small flow class (Moog G761-3001 / D633 size), whose
    # catalogue response is -90 deg at about 100-200 Hz. 100 Hz, the slow end, with the usual damping of a
    # second-order fit of a flapper-nozzle valve (Jelali & Kroll: zeta_v 0.5-0.9).
    valve_omega: 628.3  # 2*pi*100 Hz [rad/s]
    valve_zeta: 0.7     # [-]
    # Full spool stroke just above the 10 mA the driver may apply: a valve rated at the driver's limit opens fully
    # there and delivers no more flow beyond (rated flow +10 % margin of a catalogue valve).
    valve_stroke: 9.0   # [mA]; 0.9 of the driver's 10 mA: the start-up transient and steps reach it, the 1 Hz sine not
    # Null bias: catalogue servo valves hold it below 2-3 % of the rated current (Moog: < 2 %, plus a null shift of
    # < 2 % over the temperature and supply range); 3 % of 10 mA.
    valve_null: 0.3     # [mA]: 4 mm/s of piston speed at 0 mA, to be held by the loop
    # --- load (6) ---
    # The paper's forces are asymmetric "since the zero angle of the load and the zero position of the actuator
    # were not identical" (Section V). 1 mm is 63 mrad (3.6 deg) of the pendulum at r = 62.83 rad/m, a mounting
    # error of the linkage's pin; it gives 18 N of load at x1 = 0.
    dist_x0: 0.001      # [m]
    # Static friction: hydraulic-cylinder seals break away at 1.2-2 x their Coulomb friction, the excess decaying
    # within some mm/s to cm/s (Jelali & Kroll ch. 3; Armstrong-Helouvry et al., Automatica 1994): 1.5 x the
    # paper's 20 N. v_s = 10 mm/s, also above the velocity the sgn's chatter at rest reaches in one 50 us RK4 step
    # (h*(a + a_s)/m = 5 mm/s), so the plant resolves the peak.
    dist_a_s: 30.0      # [N]
    dist_v_s: 0.01      # [m/s]
    # --- structure: part of the moving mass on a spring and damper behind the piston ---
    # The paper's force shows "oscillations ... because of the structural vibration". A lab rig's load arm and
    # its coupling: a mode at 30 Hz (the first bending modes of such arms lie at 10-50 Hz), 40 % of m in it,
    # lightly damped as bolted steel structures are (zeta 2-5 %, Ewins, Modal Testing): zeta 5 %.
    struct_m: 0.2       # [kg] of m = 0.5 kg
    struct_k: 7106.0    # 0.2 kg * (2*pi*30 Hz)^2 [N/m]
    struct_c: 3.77      # 2 * 0.05 * sqrt(7106 * 0.2) [N s/m]
    # --- sensors (the encoder's and pressures' DBC quantization stays as it is) ---
    # Position: a linear sensor's zero error after homing, 0.1 mm (magnetostrictive and LVDT class: +-0.1 % of a
    # 100 mm range). Load pressure: two 250 bar transducers of +-0.2 % FS offset each: their difference, 0.5 bar.
    offset_x1: 1.0e-4   # [m]
    offset_x3: 5.0e+4   # [Pa]: 25 N of apparent force
