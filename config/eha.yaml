# eha_control parameters, in the standard ROS 2 form (ros2 run ... --ros-args --params-file).
# Defaults are the paper's Section IV values (Kim et al., TCST 2013) unless a comment says why not.
# The offline runner (./eha.sh cases) reads this same file, so nodes and offline cases agree.
/**:
  ros__parameters:
    # --- EHA model (7), paper Section IV; shared by the plant (truth) and the DOB/controller (model) ---
    m: 0.5              # piston + load mass [kg]
    A: 5.058e-4         # piston pressure area [m^2]
    k: 0.0              # load spring constant [N/m]
    b: 0.0              # viscous damping [N/(m/s)]; > 0 adds the optional viscous friction
    Ps: 2.1e+7           # supply pressure [Pa]
    alpha: 3.257e+10     # 4*beta_e*A/Vt [Pa/m]
    beta: 2.146         # 4*beta_e*Ctl/Vt [1/s]
    gamma: 7.169e+9      # 4*beta_e*Cd*w/(Vt*sqrt(rho)); the flow gain per mA is gamma*kv
    kv: 1.333e-5        # torque-motor gain [m/mA]
    rate_hz: 1000.0     # loop rate: state samples, DOB, control and reference [Hz]

plant_node:
  ros__parameters:
    stroke_limit: 0.05  # |x1| beyond this is a fault: safe stop [m]
    # --- disturbance (6): d = a*sgn(x2) + m_L*sin(r*x1) [N] ---
    disturbance_enabled: true
    dist_a: 20.0        # Coulomb friction [N]
    dist_m_L: 294.0     # load-torque amplitude [N]
    dist_r: 62.83       # pendulum angle rate [rad/m]
    # --- integration ---
    substeps: 20        # RK4 steps per period at rate_hz (50 us at 1 kHz; accuracy measured in test_plant.py)
    # --- optional realism, all off by default ---
    valve_tau: 0.0      # servo-valve first-order lag [s] (0 = ideal valve, paper (1))
    noise_x1: 0.0       # position sensor noise std [m]
    noise_x2: 0.0       # velocity sensor noise std [m/s]
    noise_x3: 0.0       # load-pressure sensor noise std [Pa]
    quant_x1: 0.0       # encoder quantization step [m] (0 = none)
    quant_x3: 0.0       # pressure quantization step [Pa] (0 = none)
    noise_seed: 1       # RNG seed for sensor noise
    # --- safety ---
    watchdog_timeout: 0.01  # no fresh valve command for this long -> 0 mA [s]
    current_limit: 10.0     # applied |u| clamp [mA]
    lockstep: true      # publish /clock and advance only when the period's command arrived

dob_node:
  ros__parameters:
    estimator: "dob"    # dob: DOB (8)-(9); friedland: Friedland estimator (36); none: d_hat = 0
    KP: 31.41592653589793    # DOB proportional gain 10*pi [N/(m/s)]
    KI: 355.3057584392169    # DOB integral gain (6*pi)^2 [N/m]
    Ka: 100.0           # Friedland gain [N s^mu / m^mu] (not given in the paper; chosen, see README)
    mu: 2.0             # Friedland exponent (> 1 so z stops at x2 = 0, as the paper notes)

controller_node:
  ros__parameters:
    law: "comp"         # comp: (25)-(29) with d_hat and VSC; nocomp: (37), d_hat = 0, no VSC; pi: PI + velocity FF
    K0: 1000.0          # integral-error gain [1/s^3]
    K1: 200000.0        # position-error gain [1/s^2]
    K2: 0.0             # velocity-error gain [1/s]; paper 2500, 0 for the sampled-data design (README)
    K3: 15.0            # pressure-error gain [1/s]; paper 600, 15 for the sampled-data design (README)
    K1v: 100.0          # backstepping velocity gain [1/s]
    d_tilde_max: 5.0    # VSC amplitude, bound on DOB error [N]
    tanh_h: 1.0e+5       # tanh slope h of Remark 5 [1/m] (sigma is in metres with p1 = 1)
    p0: 0.0             # switching-surface weight on e0 [1/s]
    p1: 1.0             # switching-surface weight on e1 [-]
    p2: 0.0             # switching-surface weight on e2 [s]
    flow_velocity: "desired"  # desired: alpha*x2* (sampled-data design); measured: alpha*x2 (literal (27))
    ff_lead: 0.5        # feed-forward lead [periods]: 0.5 centres the ZOH; 0 is the literal law
    dhat_rate: true     # include the backward-difference d_hat' in x3*' (the paper leaves it implicit)
    pi_Kp: 7440.0       # PI baseline proportional gain [mA/m]
    pi_Ki: 74400.0      # PI baseline integral gain [mA/(m s)]
    pi_Kff: 74.4        # PI baseline velocity feed-forward [mA/(m/s)] = alpha/(gamma*kv*sqrt(Ps))
    u_max: 10.0         # commanded |u| limit [mA]
    state_timeout: 0.01 # state older than this -> 0 mA and a fault [s]

reference_node:
  ros__parameters:
    profile: "sine"     # sine | step | chirp | multisine
    amplitude: 0.008    # [m]
    frequency: 1.0      # sine frequency [Hz]
    step_time: 0.5      # smoothed-step start [s]
    step_rise: 0.2      # smoothed-step rise time [s]
    chirp_f0: 0.2       # chirp start frequency [Hz]
    chirp_f1: 5.0       # chirp end frequency [Hz]
    chirp_T: 6.0        # chirp sweep duration [s]
    multisine_freqs: [0.5, 1.0, 2.0, 3.5]   # [Hz]
    horizon_points: 1   # trajectory points per message

recorder_node:
  ros__parameters:
    output: ""          # bag path; empty = runs/<timestamp>.mcap
    chunk_size: 262144  # MCAP chunk size [bytes]
    flush_period: 1.0   # chunks flushed at least this often [s]
