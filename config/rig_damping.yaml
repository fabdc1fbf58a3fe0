# The hydraulic mode's damping for a rig whose load sits on a compliant structure, for the paper's model
# (config/eha.yaml): the sampled-data damping with the pressure feedback one period late (Kd3d) as well.
#   ./eha.sh cases|run|robustness --params config/rig_damping.yaml
# With part of the moving mass behind a spring the oil column carries the piston alone at the hydraulic mode:
# 914 Hz becomes 1.18 kHz for 0.2 of 0.5 kg (config/rig_like.yaml), seen at 180 Hz by a 1 kHz sampler (not
# reversed, where 914 Hz is seen at 86 Hz reversed). The derived Kd3, Kd2 (derive_damping) damp the 914 Hz mode
# and make the 1.18 kHz one grow (+25 /s); no (Kd3, Kd2) pair damps both. The late term turns the feedback's
# phase by a different angle at each alias, and these gains damp both (docs/design.md "Case 4 against PI + FF
# on the rig effects"). Chosen on a grid for the worst decay rate over the model, the model with its structure,
# mass x1.25 and theta_hat at 0.5 and 2; the design (derive_damping) does not choose Kd3d, so they are given.
controller_node:
  ros__parameters:
    derive_damping: false
    Kd3: 125.0          # [1/s]
    Kd2: -0.12          # [-]
    Kd3d: -625.0        # [1/s]
