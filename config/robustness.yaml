# Plant-vs-model variants for ./eha.sh robustness. Each variant says how the simulated plant differs
# from the model the DOB and the controller use (the parameters of the run, config/eha.yaml by default):
#   scale:  {name: factor}        plant parameter = factor x the model's value
#   set:    {name: value}         plant parameter = value (model parameters, valve_tau, sensor noise/quantization)
#   events: [{t: T, scale|set: {...}}]  the same, from simulated time T [s] on (e.g. the supply dropping)
#   model_too: true               the DOB and the controller get the same model values (plant = model)
# Names: the model (m, A, k, b, Ps, alpha, beta, gamma, kv), the disturbance (dist_a, dist_m_L, dist_r),
# valve_tau [s], the sensors (noise_x1 [m], noise_x2 [m/s], noise_x3 [Pa], quant_x1 [m], quant_x3 [Pa],
# noise_seed, offset_x1 [m], offset_x3 [Pa]) and the other rig effects (config/eha.yaml plant_node; their
# variants: config/robustness_rig.yaml).
variants:
  nominal: {}
  alpha x0.7: {scale: {alpha: 0.7}}
  alpha x1.3: {scale: {alpha: 1.3}}
  gamma x0.8: {scale: {gamma: 0.8}}
  gamma x1.2: {scale: {gamma: 1.2}}
  Ps x0.8: {scale: {Ps: 0.8}}
  Ps to x0.8 at 3 s: {events: [{t: 3.0, scale: {Ps: 0.8}}]}
  m x0.5: {scale: {m: 0.5}}
  m x2: {scale: {m: 2.0}}
  beta x3: {scale: {beta: 3.0}}
  b = 200 N s/m: {set: {b: 200.0}}
  valve lag 1 ms: {set: {valve_tau: 0.001}}
  encoder 1 um, pressure noise 0.1 bar: {set: {quant_x1: 1.0e-6, noise_x3: 1.0e+4}}
