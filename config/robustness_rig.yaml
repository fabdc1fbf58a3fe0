# The rig effects of config/rig_like.yaml one at a time, and all of them, as ./eha.sh robustness variants:
#   ./eha.sh robustness --variants config/robustness_rig.yaml
# The plant gets the effect; the DOB and the controller keep the model (config/eha.yaml, or --params).
# The values are rig_like.yaml's (test_robustness.py checks they agree); why each: that file's comments.
variants:
  ideal: {}
  spool 100 Hz: {set: {valve_omega: 628.3, valve_zeta: 0.7}}
  stroke 9 mA: {set: {valve_stroke: 9.0}}
  null bias 0.3 mA: {set: {valve_null: 0.3}}
  load offset 1 mm: {set: {dist_x0: 0.001}}
  Stribeck 30 N: {set: {dist_a_s: 30.0, dist_v_s: 0.01}}
  structure 30 Hz: {set: {struct_m: 0.2, struct_k: 7106.0, struct_c: 3.77}}
  sensor offsets: {set: {offset_x1: 1.0e-4, offset_x3: 5.0e+4}}
  rig-like (all): {set: {valve_omega: 628.3, valve_zeta: 0.7, valve_stroke: 9.0, valve_null: 0.3, dist_x0: 0.001,
                         dist_a_s: 30.0, dist_v_s: 0.01, struct_m: 0.2, struct_k: 7106.0, struct_c: 3.77,
                         offset_x1: 1.0e-4, offset_x3: 5.0e+4}}
