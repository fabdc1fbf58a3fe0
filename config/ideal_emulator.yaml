# Overlay: the rig emulator with the paper's ideal plant (model (7) as the controller has it, no rig
# effects), for measuring the rig path's timing and cost against the model itself. `./eha.sh bench
# --can-ab` and `python -m eha_control.tools.can_ab` use it unless --plant rig or --params is given;
# without it, `run --with-emulator` emulates a rig-like plant (rig_emulator.plant_profile, config/rig_like.yaml).
rig_emulator:
  ros__parameters:
    plant_profile: ""
