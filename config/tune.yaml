# ./eha.sh tune's search space: the design's free parameters. Each: the params-file section it lives in
# (/** reaches the DOB and the controller's design), its bounds (within its parameter spec's range,
# eha_control/param_specs.py; log: true searches log-uniformly) and why: where the bounds come from.
# The shipped values (config/eha.yaml) lie inside every range.
space:
  K1v: {section: controller_node, low: 20.0, high: 500.0, log: true,
        why: "backstepping velocity gain around the shipped 100 1/s: a decade below the 1 kHz loop's Nyquist and a loop no slower than 3 Hz"}
  K0v: {section: controller_node, low: 500.0, high: 50000.0, log: true,
        why: "flow-velocity integral gain: a decade either side of the shipped 5000 1/s^2 (K0v/K1v = 50 rad/s)"}
  K3: {section: controller_node, low: 3.0, high: 100.0, log: true,
       why: "pressure-error gain: the sampled-data design's 15 1/s, from 5x lower up to where the 1 kHz loop's pressure mode gets fast"}
  adapt_rate: {section: controller_node, low: 0.5, high: 50.0, log: true,
               why: "flow-gain adaptation: a decade either side of the shipped 5 1/s"}
  adapt_filter_hz: {section: controller_node, low: 2.0, high: 200.0, log: true,
                    why: "flow-balance low-pass: above the 1 Hz reference, below the 500 Hz Nyquist"}
  KP: {section: "/**", low: 3.0, high: 300.0, log: true,
       why: "DOB proportional gain: a decade either side of the paper's 10*pi N s/m"}
  KI: {section: "/**", low: 30.0, high: 5000.0, log: true,
       why: "DOB integral gain: about a decade either side of the paper's (6*pi)^2 N/m"}
  velocity_bandwidth_hz: {section: can_bridge_node, low: 30.0, high: 400.0, log: true,
                          why: "velocity estimator: error (1/30)^2 of the 1 Hz sine's velocity at the low end, below the 500 Hz Nyquist at the high end"}
