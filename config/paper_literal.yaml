# The paper's continuous law (27)-(29) transcribed literally: measured-velocity flow cancellation
# alpha*x2, K2 = 2500, K3 = 600, no feed-forward lead, d_hat' neglected, and none of the sampled-data
# additions (damping Kd3/Kd2, the flow-term integral K0v, flow-gain adaptation). Use with --params to
# reproduce the 1 kHz instability that docs/design.md documents (it works at 10 kHz).
controller_node:
  ros__parameters:
    K2: 2500.0
    K3: 600.0
    flow_velocity: "measured"
    ff_lead: 0.0
    dhat_rate: false
    derive_damping: false
    Kd3: 0.0
    Kd2: 0.0
    K0v: 0.0
    adapt: false
