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
    # --- DOB gains (8)-(9): here because dob_node runs them and the controller's sampled-data design
    #     (derive_damping) has the DOB in its loop ---
    KP: 31.41592653589793    # DOB proportional gain 10*pi [N/(m/s)]
    KI: 355.3057584392169    # DOB integral gain (6*pi)^2 [N/m]
    rate_hz: 1000.0     # loop rate: state samples, DOB, control and reference [Hz]
    clock_every: 10     # lockstep: the plant publishes /clock every 10 periods (100 Hz, like gazebo_ros's
                        # publish_rate; the data carry exact sample stamps) and the reference node sends one
                        # trajectory per /clock; shared so the two agree
    cpu_dma_latency: 0  # every node (and rig_emulator) holds /dev/cpu_dma_latency at 0 us while it runs: idle CPUs
                        # poll instead of halting, so 1 kHz wake-ups are prompt and cheap (as cyclictest does; needs
                        # root, else logged). On this 2-core VM: CAN-mode CPU 26 -> 17 s per 10 s run, RMS 0.2-0.9
                        # -> 0.04-0.08 mm (docs/performance.md "Idle states"). Costs power: -1 leaves the system setting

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
    # --- rig effects, all off here (the paper's ideal plant); config/rig_like.yaml turns them on.
    #     The plant's only: the DOB and the controller keep the model (7). docs/design.md "Rig effects" ---
    valve_omega: 0.0    # spool natural frequency omega_v [rad/s] (0 = the spool follows the current)
    valve_zeta: 0.7     # spool damping ratio zeta_v [-] (used when valve_omega > 0)
    valve_stroke: 0.0   # full spool stroke as the current that reaches it: the flow limit [mA] (0 = none)
    valve_null: 0.0     # null bias: the current at which the valve delivers no flow [mA]
    dist_x0: 0.0        # the load's zero offset: m_L*sin(r*(x1 - x0)) [m]
    dist_a_s: 0.0       # static friction at rest [N]; at or below dist_a: Coulomb a only
    dist_v_s: 0.001     # Stribeck velocity: the static excess decays as exp(-(x2/v_s)^2) [m/s]
    struct_m: 0.0       # load mass behind the structure's spring, part of m [kg]
    struct_k: 0.0       # structure stiffness [N/m] (0 = rigid: no structural mode)
    struct_c: 0.0       # structure damping [N s/m]
    offset_x1: 0.0      # position sensor offset [m]
    offset_x3: 0.0      # load-pressure sensor offset [Pa]
    # --- safety ---
    watchdog_timeout: 0.006 # no fresh valve command for this long -> 0 mA [s] (checked each period: 0 mA within 7 ms)
    current_limit: 10.0     # applied |u| clamp [mA]
    rt_priority: 10         # realtime: SCHED_FIFO priority of all the node's threads (0 = normal; needs
                            # CAP_SYS_NICE, else logged and normal). The whole 1 kHz chain (plant, DOB,
                            # controller, DDS threads included) or none of it: see docs/design.md "Realtime"
    nice: -10               # nice of the node's threads: the 1 kHz chain first (needs CAP_SYS_NICE; logged if refused)
    lockstep: true      # publish /clock and advance only when the period's command arrived

dob_node:
  ros__parameters:
    estimator: "dob"    # dob: DOB (8)-(9); friedland: Friedland estimator (36); none: d_hat = 0
    Ka: 100.0           # Friedland gain [N s^mu / m^mu] (not given in the paper; chosen, see docs/design.md)
    mu: 2.0             # Friedland exponent (> 1 so z stops at x2 = 0, as the paper notes)
    rt_priority: 10     # realtime: SCHED_FIFO priority of all the node's threads (0 = normal; as plant_node's)
    nice: -10           # nice of the node's threads: on the 1 kHz chain (needs CAP_SYS_NICE; logged if refused)

controller_node:
  ros__parameters:
    law: "comp"         # comp: (25)-(29) with d_hat and VSC; nocomp: (37), d_hat = 0, no VSC; pi: PI + velocity FF
    K0: 1000.0          # integral-error gain [1/s^3]
    K1: 200000.0        # position-error gain [1/s^2]
    K2: 0.0             # velocity-error gain [1/s]; paper 2500, 0 for the sampled-data design (docs/design.md)
    K3: 15.0            # pressure-error gain [1/s]; paper 600, 15 for the sampled-data design (docs/design.md)
    K1v: 100.0          # backstepping velocity gain [1/s]
    K0v: 5000.0           # flow-velocity integral gain: the flow term is alpha*(x1d' - K1v*e1 - K0v*e0) [1/s^2]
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
    # --- sampled-data damping of the hydraulic mode (docs/design.md "Gains that follow the model") ---
    derive_damping: true  # Kd3, Kd2 from the model (at start and on a live model change); false: the values below
    design_nice: 19       # realtime: nice of the worker that designs after a live model change (never competes with the loop)
    Kd3: -450.0         # dynamic pressure feedback u_b -= Kd3*(e3 - e3_lp), signed [1/s] (derived for this model)
    Kd2: -0.07          # dynamic velocity feedback u_b -= Kd2*alpha*(e2 - e2_lp), signed [-] (derived for this model)
    Kd3d: 0.0           # the pressure feedback one period late: u_b -= Kd3d*(e3 - e3_lp) of the last step, signed [1/s]
    dpf_hz: 50.0        # corner of the low-passes e3_lp, e2_lp: the feedback acts on what lies above [Hz]
    command_delay: 4.5e-4 # realtime: a sample's current reaches the valve this long after the sample [s] (sample_delay
                          # + compute + DDS, 0.42 ms median measured); the design assumes it (a damping designed for 0
                          # grows at +19 /s at 0.45 ms). Lockstep: 0. ./eha.sh run --mode can: can_bridge_node.tx_offset
    # --- flow-gain adaptation (docs/design.md "Flow-gain adaptation") ---
    adapt: true         # adapt theta_hat, the valve's flow gain relative to the model's (comp and nocomp laws)
    adapt_rate: 5.0     # rate at which theta_hat follows the flow balance while the valve moves oil [1/s]
    adapt_filter_hz: 20.0 # both sides of the flow balance low-pass filtered here (ringing and noise are not flow) [Hz]
    adapt_v_min: 0.005  # commanded flow below alpha*adapt_v_min (a piston at 5 mm/s): theta_hat held (dead zone) [m/s]
    theta_min: 0.5      # projection bounds of theta_hat [-]: the valve delivers between half ...
    theta_max: 2.0      # ... and twice the model's flow
    null_rate: 2.0      # rate at which i0_hat, the valve's null bias (its current of no flow), follows the flow balance:
                        # below the 1 Hz reference, so a gain error (which follows the flow) is not taken for it [1/s]
    null_max: 1.0       # |i0_hat| <= 1 mA: catalogue null bias < 2-3 % of the rated current plus < 2 % null shift [mA]
    state_timeout: 0.006 # state (from its reception), d_hat or reference older than this -> 0 mA and a fault [s]
    sample_age_limit: 0.05 # realtime: a state sampled longer ago than this (its stamp) when its step comes -> 0 mA
                        # and a fault: a chain that stays that far behind commands from the past (400 ms behind
                        # beside a hog: 15 mm). Not state_timeout: a backlog of 8-18 ms after a stall, answered in
                        # a burst that ends with the newest state, costs nothing; 0 mA for it cost 0.4-1.8 mm [s]
    reference_history: 0.1 # the trajectories of the last 100 ms are kept: a state answered late (a chain catching
                        # up after a stall) finds its reference instead of a 0 mA "reference stale" [s]
    sample_delay: 3.5e-4  # realtime: the control deadline is phase-locked this long after each state sample [s]
    rt_priority: 10     # realtime: SCHED_FIFO priority of all the node's threads (0 = normal; as plant_node's)
    nice: -10           # nice of the node's threads: the 1 kHz chain first (needs CAP_SYS_NICE; logged if refused)

reference_node:
  ros__parameters:
    profile: "sine"     # sine | step | chirp | multisine | ident (for ./eha.sh identify: docs/identification.md)
    amplitude: 0.008    # [m]
    frequency: 1.0      # sine frequency [Hz]
    step_time: 0.5      # smoothed-step start [s]
    step_rise: 0.2      # smoothed-step rise time [s]
    chirp_f0: 0.2       # chirp start frequency [Hz]
    chirp_f1: 5.0       # chirp end frequency [Hz]
    chirp_T: 6.0        # chirp sweep duration [s]
    multisine_freqs: [0.5, 1.0, 2.0, 3.5]   # [Hz]
    ident_freqs: [0.5, 2.0, 15.0]            # ident: sines at these frequencies [Hz] ...
    ident_amplitudes: [0.018, 0.002, 0.0003] # ... of these amplitudes [m]: load angle, velocity, acceleration
    publish_period: 0.01  # realtime: one trajectory message per 10 ms ... [s]
    horizon_margin: 0.006 # ... with points reaching this far beyond the next message (= a stale bound) [s]
                          # (lockstep: one message per /clock, clock_every periods plus this margin long)
    rt_priority: 5      # realtime: SCHED_FIFO for all threads, below the chain's 10: a message later than
                        # horizon_margin makes the controller command 0 mA (measured starved once at normal priority)

recorder_node:
  ros__parameters:
    output: ""          # bag path; empty = runs/<timestamp>.mcap
    chunk_size: 65536   # MCAP chunk size [bytes]: a chunk's zstd flush took 0.64 ms worst at 64 KiB, 4.0 ms at 256 KiB
                        # (measured), inside the composed chain's thread when the recorder is a member
    flush_period: 1.0   # chunks flushed at least this often [s]
    lockstep: true      # log times = simulation time from the data (false: system clock at reception)
    drain_quiet: 0.2    # after SIGINT/SIGTERM keep recording until nothing arrived for this long [s]
    poll_period: 0.005  # take what all topics queued every 5 ms (no wake-up per message; 2000-deep queues) [s]
    writer_nice: 0      # composed (chain_node): the bag is written by a thread of its own, never by the 1 kHz
                        # thread (a write() can wait for the disk); at normal scheduling, at this nice
    writer_realtime: true  # ... with a realtime chain, that thread at SCHED_FIFO one below the chain instead: it
                        # shares the chain's GIL, and preempted at normal scheduling while holding it, it stalled
                        # the chain (docs/performance.md "CAN: sample instants, GIL inversion")
    nice: -10           # as the lockstep chain, which runs flat out: at 0 the recorder's DDS threads starved and a
                        # 1 s lockstep bag lost its last 293 states (the plant exited before DDS repaired them)
    drain_timeout: 5.0  # ... but close after this long at most [s]

live_node:
  ros__parameters:
    host: "127.0.0.1"   # the Foxglove WebSocket server binds here: this machine only ("0.0.0.0": every interface)
    port: 8765          # its TCP port (Foxglove's default; 0 = any free port, printed)
    poll_period: 0.02   # take what every topic queued every 20 ms and send it (50 wake-ups/s, off the 1 kHz chain) [s]
    backlog: 8192       # messages buffered per client (8 s of /eha/state); a client further behind loses the oldest
    nice: 10            # below the chain and the recorder: the view waits, the loop does not

chain_node:
  ros__parameters:
    # ./eha.sh run --compose, or ros2 run eha_control chain_node: the 1 kHz chain's nodes in one process
    # (docs/design.md "Composed chain"); each member keeps its own section below and above
    # --mode can: can_bridge_node in place of plant_node. The reference and the recorder as members: their readers
    # of the chain's topics in the writers' process (a reader in another process cost each writer a UDP send per
    # message, ~75 us of its CPU; docs/performance.md "CAN: cost and priorities"); the recorder closes the bag last
    members: ["plant_node", "dob_node", "controller_node", "reference_node", "recorder_node"]
    rt_priority: 10     # realtime: SCHED_FIFO priority of all the process's threads (as the members' own, which
                        # the chain does not use: one thread runs them all)
    nice: -10           # nice of the process's threads: the 1 kHz chain first (needs CAP_SYS_NICE; logged if refused)
    fault_inject: ""    # tests only: "dob_node:N": the DOB raises once it answered N samples (the chain must end at 0 mA)

can_bridge_node:
  ros__parameters:
    # --- the bus (the rig: socketcan / can0 at 1 Mbit/s) ---
    interface: "socketcan"  # python-can interface; tests use virtual or udp_multicast (inside a netns)
    channel: "can0"         # CAN channel
    bitrate: 1000000        # [bit/s], as the DBC's Baudrate
    dbc_file: ""            # CAN database; empty = config/eha_rig.dbc
    # --- state estimation ---
    encoder_period: 0.001   # encoder sample period [s] (DBC GenMsgCycleTime of ENCODER)
    velocity_source: "estimator"  # x2 from a tracking differentiator on x1; "encoder" uses its velocity signal
    velocity_bandwidth_hz: 100.0  # estimator fn [Hz]: error ~(1/100)^2 of v on the 1 Hz sine, noise 3e-5 m/s (docs/performance.md)
    # --- supervision and recovery ---
    sensor_timeout: 0.01    # encoder or pressures older than this: no /eha/state, 0 mA [s]
    silence_timeout: 5.0    # no frame at all for this long: reopen the bus (a wedged adapter) [s] (0 = never)
    send_timeout: 0.0005    # bus.send timeout [s]
    send_error_limit: 10    # consecutive send errors treated as bus-off
    reopen_backoff: 0.1     # first wait before reopening the bus [s]; doubles per failure
    reopen_backoff_max: 2.0 # back-off ceiling [s]
    stamp_max_skew: 0.5     # frame timestamps further than this from the system clock are replaced [s]
    neutral_frames: 3       # 0 mA / enable 0 frames sent at shutdown
    rx_buffer_bytes: 4194304  # socket receive buffer (socketcan, udp_multicast): ~1 s of frames, not ~50 ms [bytes]
    rt_priority: 50         # SCHED_FIFO priority of the CAN I/O process (no DDS threads in it; 0 = normal; needs CAP_SYS_NICE)
    io_process: true        # CAN I/O (rx, guard, 1 kHz VALVE_CMD) in a child process: never waits for rclpy's GIL
    chain_io: true          # composed: the chain's thread receives, answers and sends VALVE_CMD itself (no I/O child;
                            # a stalled chain sends nothing and the driver's own watchdog gives 0 mA). false: the I/O child
    chain_rt_priority: 10   # ./eha.sh run --mode can sets dob_node's, controller_node's and chain_node's rt_priority to
                            # this: the 1 kHz chain above the recorder and reference (5), below its I/O child (50)
                            # and the emulator (60); at 0 a normal-priority process cost the chain its rate
                            # (docs/performance.md "CAN: cost and priorities")
    nice: 0                 # nice of this node's threads (not the I/O child's). -10 for this node and the emulator
                            # measured no better: RMS <= 0.1 mm in 8 of 12 runs, against 12 of 15 at 0 (docs/performance.md)
    tx_phase_lock: true     # VALVE_CMD deadlines follow the ENCODER frames: a constant one-sample command delay
    tx_offset: 0.0008       # locked: VALVE_CMD 0.8 ms after each encoder frame (controller answers at ~0.4-0.6 ms) [s]
    tx_phase_gain: 0.05     # locked: phase error corrected per frame (time constant ~20 frames)
    pair_timeout: 0.0003    # an encoder sample waits this long for the PRESSURES frame after it (the rig sends them
                            # back to back, ~20 us apart), else it goes with the latest pressures [s]
    sample_clock: true      # /eha/state's stamp is the ENCODER sample instant: the lower envelope of the frames'
                            # arrivals on the encoder_period grid (a late frame keeps its sample's time; docs/design.md
                            # "Sample times"); false = each frame's arrival
    sample_clock_window: 100  # frames whose arrivals bound the grid (a sliding minimum): a sender clock 100 ppm slow
                            # is followed within 10 us [-]
    sample_clock_resync: 0.008  # a frame later than this behind the grid restarts it at that arrival; under the
                            # 16-frame counter wrap (16 ms), above the 6 ms watchdog [s]
    # --- valve guard (the driver has its own watchdog and limit as well) ---
    watchdog_timeout: 0.006 # no fresh valve command for this long -> 0 mA [s] (checked each period: 0 mA within 7 ms)
    current_limit: 10.0     # applied |u| clamp [mA]
    stroke_limit: 0.05      # |x1| beyond this latches a safe stop (clear: ~/clear_fault) [m]
    stroke_hysteresis: 0.001  # after a clear: retract only until this far back inside [m]
    lockstep: false         # the bridge runs in real time only
    min_state_subscribers: 0  # start gate: publish /eha/state once it has this many subscribers (eha.sh run: 4)
    wait_for_recorder: false  # start gate: ... and the recorder is ready (eha.sh run: true)
    wait_for_answers: false   # start gate: ... and DOB, controller, reference announced on /eha/ready (eha.sh run: true)
    # --- signal-name map: DBC message/signal names ("" = not in this DBC); defaults = eha_rig.dbc ---
    dbc_valve_cmd_msg: "VALVE_CMD"
    dbc_valve_current: "current_cmd"
    dbc_valve_enable: "enable"
    dbc_valve_counter: "counter"
    dbc_valve_crc: "crc"
    dbc_encoder_msg: "ENCODER"
    dbc_encoder_position: "position"
    dbc_encoder_velocity: "velocity"
    dbc_encoder_counter: "counter"
    dbc_encoder_crc: "crc"
    dbc_pressures_msg: "PRESSURES"
    dbc_pressure_a: "p_a"
    dbc_pressure_b: "p_b"
    dbc_pressures_counter: "counter"
    dbc_pressures_crc: "crc"
    dbc_supply_msg: "SUPPLY"
    dbc_supply_pressure: "p_supply"
    dbc_supply_temp: "oil_temp"
    dbc_supply_counter: "counter"
    dbc_supply_crc: "crc"
    dbc_status_msg: "DRIVER_STATUS"
    dbc_status_current: "current_applied"
    dbc_status_bits: "status_bits"
    dbc_status_cmd_age: "cmd_age"
    dbc_status_bad_frames: "bad_cmd_frames"
    dbc_status_bus_off_count: "bus_off_count"
    dbc_status_state: "state"
    dbc_status_counter: "counter"
    dbc_status_crc: "crc"

rig_emulator:
  ros__parameters:
    # not a ROS node: eha_sim/rig_emulator.py reads plant_node (physics, sensors, watchdog_timeout, current_limit,
    # stroke_limit), then this section: the emulator's own settings below, or plant_node's keys to differ from it
    rt_priority: 60         # SCHED_FIFO priority of the emulator loop (0 = normal): above everything of the product,
                            # as physics is: an emulator that runs late bunches its frames and the run measures the
                            # fixture (its overruns are counted and shown in the run summary)
    nice: 0                 # nice of the emulator process (see can_bridge_node: nice)
    drop_rate: 0.0          # fraction of sensor frames (ENCODER, PRESSURES, SUPPLY) not sent [-]
    latency_steps: 0        # sensor frames are sent this many steps after sampling [-]
    supply_period: 0.0      # SUPPLY period [s]; 0 = the DBC's GenMsgCycleTime (10 ms)
    status_period: 0.0      # DRIVER_STATUS period [s]; 0 = the DBC's GenMsgCycleTime (10 ms)
    oil_temp: 40.0          # reported oil temperature [degC]
    noise_ps: 0.0           # supply-pressure noise std [Pa]
    fault_seed: 7           # RNG seed of drop_rate [-]
    bus_off_report: 0.1     # the BUS_OFF status bit stays set this long after recovery [s]
    require_counter_progress: true  # a VALVE_CMD repeating the previous counter is stale
    plant_profile: "rig_like.yaml"  # the emulator process (./eha.sh rig, run --with-emulator) lays the plant_node
                            # section of this params file (in config/ when a bare name) over plant_node, before
                            # this section: an emulated rig behaves like a rig (docs/design.md "Rig effects").
                            # "" = plant_node as it is (the ideal plant of the paper cases)
