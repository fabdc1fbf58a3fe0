# Monte Carlo ranges for ./eha.sh robustness --samples N [--seed S]: a rig-like plant drawn per sample.
# Each range: uniform: [low, high] or normal: [mean, std] (clipped to the parameter's spec range),
# scale: true for factors of the model's value (config/eha.yaml, or --params), and why: its source.
# The plant gets the drawn values; the DOB and the controller keep the model. Sample i of seed S draws
# from (S, i) alone, as does its sensor-noise seed. Units as in config/eha.yaml; the rig effects'
# equations and sources: docs/design.md "Rig effects"; their single values: config/rig_like.yaml.
velocity: estimator  # x2 from the CAN bridge's estimator on x1 (can_bridge_node.velocity_bandwidth_hz), as on the rig
ranges:
  # --- the model (7): the plant's truth about the model the controller uses ---
  alpha: {uniform: [0.7, 1.3], scale: true, why: "4 beta_e A/Vt: entrained air and hose compliance move beta_e by +-30 % (Merritt ch. 2)"}
  beta: {uniform: [0.5, 3.0], scale: true, why: "leakage Ctl of a worn or a new cylinder seal, and with oil temperature"}
  gamma: {uniform: [0.85, 1.15], scale: true, why: "flow gain of a catalogue servo valve: +-10 % rated flow, +-5 % with the orifice's Cd"}
  m: {uniform: [0.9, 1.2], scale: true, why: "moving mass: fittings, oil in the piston chambers and the linkage not weighed"}
  Ps: {normal: [1.0, 0.03], scale: true, why: "supply pressure held by a relief or pressure-compensated pump within a few %"}
  b: {uniform: [0.0, 200.0], why: "viscous friction of the seals, 0 in the model; 200 N s/m is the robustness.yaml variant"}
  # --- the load (6) ---
  dist_a: {uniform: [0.5, 1.5], scale: true, why: "Coulomb friction of cylinder seals with temperature and wear (Jelali & Kroll ch. 3)"}
  dist_m_L: {uniform: [0.9, 1.1], scale: true, why: "pendulum weight: +-10 % of attached payload"}
  dist_x0: {uniform: [-0.0014, 0.0014], why: "load zero offset: 1-5 deg mounting error of the pendulum = 0.3-1.4 mm (paper Section V)"}
  dist_a_s: {uniform: [24.0, 40.0], why: "Stribeck breakaway 1.2-2 x the 20 N Coulomb friction (Armstrong-Helouvry et al. 1994)"}
  dist_v_s: {uniform: [0.006, 0.03], why: "Stribeck velocity mm/s to cm/s, above the 5 mm/s the plant's RK4 step resolves"}
  # --- the servo valve ---
  valve_omega: {uniform: [314.2, 1256.6], why: "spool -90 deg at 50-200 Hz for small flow classes (Moog G761/D633 catalogue)"}
  valve_zeta: {uniform: [0.5, 0.9], why: "second-order fit of a flapper-nozzle valve (Jelali & Kroll: zeta_v 0.5-0.9)"}
  valve_stroke: {uniform: [9.0, 11.0], why: "full stroke at the rated 10 mA, +-10 %"}
  valve_null: {normal: [0.0, 0.15], why: "null bias within 3 % of 10 mA at 2 std (Moog: < 2 % plus < 2 % null shift)"}
  # --- structure: part of m on a spring and damper behind the piston ---
  struct_m: {uniform: [0.1, 0.3], why: "20-60 % of the 0.5 kg moving mass in the load arm"}
  struct_k: {uniform: [2000.0, 15000.0], why: "first bending mode 10-50 Hz with struct_m (lab load arms and couplings)"}
  struct_c: {uniform: [1.5, 5.0], why: "2-5 % damping of bolted steel structures (Ewins, Modal Testing)"}
  # --- sensors ---
  offset_x1: {uniform: [-1.0e-4, 1.0e-4], why: "position zero after homing: +-0.1 % of a 100 mm range (LVDT, magnetostrictive)"}
  offset_x3: {uniform: [-5.0e+4, 5.0e+4], why: "two 250 bar transducers at +-0.2 % FS offset each: their difference"}
  noise_x3: {uniform: [0.0, 1.0e+4], why: "pressure noise up to 0.1 bar (the robustness.yaml variant)"}
  quant_x1: {uniform: [0.0, 1.0e-6], why: "encoder resolution up to 1 um"}
