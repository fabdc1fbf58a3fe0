"""Parameter descriptions, units and ranges for every node (defaults live in config/eha.yaml)."""
from __future__ import annotations

import math

# The choices of every enum parameter; the cores that interpret them check against these same tuples.
ENUMS: dict[str, tuple[str, ...]] = {
    "estimator": ("dob", "friedland", "none"),
    "law": ("comp", "nocomp", "pi"),
    "flow_velocity": ("desired", "measured"),
    "profile": ("sine", "step", "chirp", "multisine", "ident"),
    "velocity_source": ("estimator", "encoder"),
}

# name: (description, unit, min, max); min/max None for strings and booleans
Spec = tuple[str, str, float | None, float | None]


def numeric_range(spec: Spec) -> tuple[float, float]:
    """The [low, high] of a numeric parameter's spec (ValueError for a spec without bounds: path, enum, bool)."""
    lo, hi = spec[2], spec[3]
    if lo is None or hi is None:
        raise ValueError(f"a parameter of kind {spec[1]!r} has no numeric range")
    return float(lo), float(hi)


RT = {"rt_priority": ("realtime mode: SCHED_FIFO priority of all the node's threads, 0 = normal scheduling",
                      "-", 0, 98)}
NICE = {"nice": ("nice value of the node's threads (< 0 needs CAP_SYS_NICE; failure is logged)", "-",
                 -20, 19)}
CPU_DMA = {"cpu_dma_latency": ("hold /dev/cpu_dma_latency at this while the node runs: 0 keeps idle CPUs polling, "
                                 "so wake-ups are fast and cheap (needs root; failure is logged); -1 = leave it", "us",
                                 -1, 2000000000)}
# DOB, controller, reference: answer nothing until each /eha writer has this many matched readers
MIN_SUBSCRIBERS = {"min_subscribers": ("start: every /eha data writer has this many matched readers first "
                                       "(eha.sh run: 2, the next node and the recorder)", "-", 0, 100)}
NODE_COMMON = {
    "lockstep": ("lockstep with /clock (else realtime)", "bool", None, None),
    "summary_path": ("write a JSON summary here at exit ('' = none)", "path", None, None),
}
MODEL = {
    "m": ("piston + load mass", "kg", 1e-3, 1e4),
    "A": ("piston pressure area", "m^2", 1e-7, 1.0),
    "k": ("load spring constant", "N/m", 0.0, 1e9),
    "b": ("viscous damping", "N s/m", 0.0, 1e7),
    "Ps": ("supply pressure", "Pa", 1e5, 1e8),
    "alpha": ("4 beta_e A / Vt", "Pa/m", 1e6, 1e14),
    "beta": ("4 beta_e Ctl / Vt", "1/s", 0.0, 1e6),
    "gamma": ("valve coefficient (flow gain gamma*kv)", "Pa^0.5/(m s)", 1e3, 1e14),
    "kv": ("torque-motor gain", "m/mA", 1e-9, 1e-2),
    "rate_hz": ("loop rate", "Hz", 10.0, 20000.0),
}
PLANT = {
    **MODEL,
    "stroke_limit": ("|x1| beyond this stops the plant safely", "m", 1e-4, 10.0),
    "disturbance_enabled": ("apply disturbance (6)", "bool", None, None),
    "dist_a": ("Coulomb friction a", "N", 0.0, 1e6),
    "dist_m_L": ("load amplitude m_L", "N", 0.0, 1e6),
    "dist_r": ("pendulum rate r", "rad/m", 0.0, 1e6),
    "substeps": ("RK4 steps per period", "-", 1, 1000),
    "valve_tau": ("servo-valve lag, 0 = ideal", "s", 0.0, 1.0),
    # rig effects (docs/design.md "Rig effects"), each off at 0
    "valve_omega": ("rig: spool natural frequency omega_v, 0 = the spool follows the current", "rad/s", 0.0, 2e4),
    "valve_zeta": ("rig: spool damping ratio zeta_v", "-", 0.0, 10.0),
    "valve_stroke": ("rig: full spool stroke as the current that reaches it (flow limit), 0 = none", "mA", 0.0, 100.0),
    "valve_null": ("rig: valve null bias, the current of zero flow", "mA", -10.0, 10.0),
    "dist_x0": ("rig: the load's zero offset x0 in m_L*sin(r*(x1 - x0))", "m", -0.1, 0.1),
    "dist_a_s": ("rig: static friction at rest (Stribeck), at or below dist_a = none", "N", 0.0, 1e6),
    "dist_v_s": ("rig: Stribeck velocity", "m/s", 0.0, 10.0),
    "struct_m": ("rig: load mass behind the structure's spring, part of m", "kg", 0.0, 1e4),
    "struct_k": ("rig: structure stiffness between piston and load mass, 0 = rigid", "N/m", 0.0, 1e9),
    "struct_c": ("rig: structure damping", "N s/m", 0.0, 1e6),
    "offset_x1": ("rig: position sensor offset", "m", -0.1, 0.1),
    "offset_x3": ("rig: load-pressure sensor offset", "Pa", -1e7, 1e7),
    "noise_x1": ("position noise std", "m", 0.0, 1.0),
    "noise_x2": ("velocity noise std", "m/s", 0.0, 10.0),
    "noise_x3": ("pressure noise std", "Pa", 0.0, 1e8),
    "quant_x1": ("position quantization step", "m", 0.0, 1.0),
    "quant_x3": ("pressure quantization step", "Pa", 0.0, 1e8),
    "noise_seed": ("sensor noise seed", "-", 0, 2**31 - 1),
    "watchdog_timeout": ("no fresh valve command for this long -> 0 mA", "s", 1e-4, 10.0),
    "current_limit": ("applied |u| clamp", "mA", 0.0, 100.0),
    **RT,
    **NICE,
    **CPU_DMA,
    **NODE_COMMON,
    "duration": ("simulated run length, 0 = until stopped", "s", 0.0, 1e6),
    "min_state_subscribers": ("the start waits for this many /eha/state subscribers", "-", 0, 100),
    "wait_for_answers": ("start gate: ... and DOB, controller and reference have announced on /eha/ready "
                         "(eha.sh run: true)", "bool", None, None),
    "wait_for_recorder": ("the start waits for the recorder's ready flag (/eha/recorder/ready)", "bool", None, None),
    "min_clock_subscribers": ("lockstep: the start also waits for this many /clock subscribers", "-", 0, 100),
    "clock_every": ("lockstep: publish /clock every this many periods (the data carry exact stamps)", "-", 1, 1000),
}
DOB = {
    **MODEL,
    "estimator": ("dob | friedland | none", "enum", None, None),
    "KP": ("DOB proportional gain", "N s/m", 0.0, 1e9),
    "KI": ("DOB integral gain", "N/m", 0.0, 1e12),
    "Ka": ("Friedland gain", "kg/s", 0.0, 1e9),
    "mu": ("Friedland exponent", "-", 1.0, 10.0),
    **RT,
    **NICE,
    **CPU_DMA,
    **NODE_COMMON,
    **MIN_SUBSCRIBERS,
}
CONTROLLER = {
    **MODEL,
    "law": ("comp | nocomp | pi", "enum", None, None),
    "K0": ("integral-error gain", "1/s^3", 0.0, 1e12),
    "K1": ("position-error gain", "1/s^2", 0.0, 1e12),
    "K2": ("velocity-error gain", "1/s", 0.0, 1e6),
    "K3": ("pressure-error gain", "1/s", 0.0, 1e6),
    "K1v": ("backstepping velocity gain", "1/s", 0.0, 1e5),
    "K0v": ("flow-velocity integral gain (the flow term's e0)", "1/s^2", 0.0, 1e8),
    "d_tilde_max": ("VSC amplitude", "N", 0.0, 1e5),
    "tanh_h": ("VSC tanh slope", "1/m", 0.0, 1e9),
    "p0": ("switching weight on e0", "1/s", 0.0, 1e6),
    "p1": ("switching weight on e1", "-", 0.0, 1e6),
    "p2": ("switching weight on e2", "s", 0.0, 1e6),
    "flow_velocity": ("desired | measured", "enum", None, None),
    "ff_lead": ("feed-forward lead", "periods", 0.0, 2.0),
    "dhat_rate": ("use d_hat' in x3*'", "bool", None, None),
    "pi_Kp": ("PI proportional gain", "mA/m", 0.0, 1e9),
    "pi_Ki": ("PI integral gain", "mA/(m s)", 0.0, 1e10),
    "pi_Kff": ("PI velocity feed-forward", "mA s/m", 0.0, 1e6),
    "u_max": ("commanded |u| limit", "mA", 1e-3, 100.0),
    "KP": ("DOB proportional gain (the design's DOB)", "N s/m", 0.0, 1e9),
    "KI": ("DOB integral gain (the design's DOB)", "N/m", 0.0, 1e12),
    "derive_damping": ("Kd3, Kd2 from the model's sampled-data design (else as given)", "bool", None, None),
    "design_nice": ("realtime: nice of the worker process that designs the damping after a live model change "
                    "(19: it never competes with the loop, and takes longer on a busy machine)", "-", 0, 19),
    "Kd3": ("dynamic pressure feedback on e3 above dpf_hz (signed)", "1/s", -1e6, 1e6),
    "Kd2": ("dynamic velocity feedback on e2 above dpf_hz, times alpha (signed)", "-", -100.0, 100.0),
    "Kd3d": ("dynamic pressure feedback on e3 above dpf_hz one period late (signed)", "1/s", -1e6, 1e6),
    "dpf_hz": ("corner of the dynamic feedbacks' low-passes", "Hz", 0.01, 1e4),
    "command_delay": ("realtime: sample to valve, assumed by the damping design (lockstep: 0)", "s", 0.0, 0.1),
    "adapt": ("adapt the flow-gain estimate theta_hat (comp, nocomp)", "bool", None, None),
    "adapt_rate": ("rate at which theta_hat follows the flow balance when excited", "1/s", 0.0, 1e4),
    "adapt_filter_hz": ("low-pass of both sides of the flow balance", "Hz", 0.01, 1e4),
    "adapt_v_min": ("commanded flow (as piston velocity) below which theta_hat is held", "m/s", 1e-9, 10.0),
    "theta_min": ("lower bound of theta_hat (projection)", "-", 1e-3, 1.0),
    "theta_max": ("upper bound of theta_hat (projection)", "-", 1.0, 1e3),
    "null_rate": ("rate at which the valve's null-bias estimate i0_hat follows the flow balance (0: held)",
                  "1/s", 0.0, 1e3),
    "null_max": ("bound of |i0_hat| (projection)", "mA", 0.0, 100.0),
    "state_timeout": ("state older than this -> 0 mA", "s", 1e-4, 10.0),
    "sample_age_limit": ("realtime: a state sampled longer ago than this when stepped -> 0 mA", "s", 1e-3, 10.0),
    "reference_history": ("reference trajectories kept this long for states answered late (a backlog)", "s",
                          0.0, 10.0),
    "sample_delay": ("realtime: control deadline this long after each state sample", "s", 0.0, 0.01),
    **RT,
    **NICE,
    **CPU_DMA,
    **NODE_COMMON,
    **MIN_SUBSCRIBERS,
}
REFERENCE = {
    "profile": ("sine | step | chirp | multisine | ident", "enum", None, None),
    "amplitude": ("reference amplitude", "m", 0.0, 1.0),
    "frequency": ("sine frequency", "Hz", 0.0, 1000.0),
    "step_time": ("smoothed-step start", "s", 0.0, 1e6),
    "step_rise": ("smoothed-step rise time", "s", 1e-4, 1e3),
    "chirp_f0": ("chirp start frequency", "Hz", 0.0, 1000.0),
    "chirp_f1": ("chirp end frequency", "Hz", 0.0, 1000.0),
    "chirp_T": ("chirp duration", "s", 1e-3, 1e6),
    "multisine_freqs": ("multisine frequencies", "Hz", None, None),
    "ident_freqs": ("identification profile: sine frequencies", "Hz", None, None),
    "ident_amplitudes": ("identification profile: sine amplitudes", "m", None, None),
    "rate_hz": ("publication rate", "Hz", 1.0, 20000.0),
    "publish_period": ("realtime: trajectory message period", "s", 1e-4, 1.0),
    "horizon_margin": ("points beyond the next message (tolerated lateness)", "s", 0.0, 1.0),
    "clock_every": ("lockstep: one trajectory per /clock, which comes every this many periods", "-", 1, 1000),
    **RT,
    **NICE,
    **CPU_DMA,
    **NODE_COMMON,
    **MIN_SUBSCRIBERS,
}
RECORDER = {
    "output": ("bag path ('' = runs/<time>.mcap)", "path", None, None),
    "chunk_size": ("MCAP chunk size", "bytes", 1024, 1 << 28),
    "flush_period": ("chunks flushed at least this often", "s", 0.01, 60.0),
    "summary_path": ("write a JSON summary here at exit ('' = none)", "path", None, None),
    "params_file": ("parameter file recorded into the bag as metadata", "path", None, None),
    "lockstep": ("log times from the data's simulation time (else the system clock)", "bool", None, None),
    "drain_quiet": ("after a stop, close once no message arrived for this long", "s", 0.01, 10.0),
    "poll_period": ("take what every topic queued this often (DDS queues hold 2000 each)", "s", 1e-4, 0.5),
    "writer_nice": ("composed (chain_node): nice of the thread that writes the bag (normal scheduling)", "-",
                    -20, 19),
    "writer_realtime": ("composed with a realtime chain: the bag writer at SCHED_FIFO one below the chain (it "
                        "shares the chain's GIL), else normal scheduling at writer_nice", "bool", None, None),
    "drain_timeout": ("after a stop, close after this long at most", "s", 0.0, 60.0),
    **NICE,
    **CPU_DMA,
}
EXTRA_DEFAULTS = {"nice": 0, "cpu_dma_latency": -1, "duration": 0.0, "min_subscribers": 0, "min_state_subscribers": 3,
                  "min_clock_subscribers": 0, "wait_for_recorder": False, "wait_for_answers": False,
                  "summary_path": "", "lockstep": True, "params_file": ""}


def rig_inconsistency(plant: dict) -> str | None:
    """Why the plant parameters' rig effects cannot go with its model, or None: the structure's load mass
    is part of the mass m, so 0 < struct_m < m when struct_k > 0."""
    if float(plant.get("struct_k", 0.0)) > 0.0 and "m" in plant:
        m, m_s = float(plant["m"]), float(plant.get("struct_m", 0.0))
        if not 0.0 < m_s < m:
            return f"struct_m={m_s:g} kg must be > 0 and below m={m:g} kg (the load mass is part of m)"
    return None


def check_value(spec: Spec, name: str, value: object) -> str | None:
    """Reason `value` is out of range for `name`, or None."""
    lo, hi = spec[2], spec[3]
    if name in ENUMS and value not in ENUMS[name]:
        return f"{name}={value!r} is not one of {' | '.join(ENUMS[name])}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{name} must be finite"
    if lo is not None and hi is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
        if not lo <= value <= hi:
            return f"{name}={value} outside [{lo}, {hi}] {spec[1]}"
    return None


# can_bridge_node: bus, DBC and signal-name map (one dbc_<key> parameter per RigCodec name-map key,
# '' = the DBC has no such signal/message), estimator, supervision and the valve guard.
CAN_NAME_PREFIX = "dbc_"
CAN_NAME_KEYS = (
    "valve_cmd_msg", "valve_current", "valve_enable", "valve_counter", "valve_crc",
    "encoder_msg", "encoder_position", "encoder_velocity", "encoder_counter", "encoder_crc",
    "pressures_msg", "pressure_a", "pressure_b", "pressures_counter", "pressures_crc",
    "supply_msg", "supply_pressure", "supply_temp", "supply_counter", "supply_crc",
    "status_msg", "status_current", "status_bits", "status_cmd_age", "status_bad_frames",
    "status_bus_off_count", "status_state", "status_counter", "status_crc",
)
CAN_BRIDGE = {
    "A": MODEL["A"],
    "rate_hz": ("VALVE_CMD rate", "Hz", 10.0, 20000.0),
    "interface": ("python-can interface: socketcan, virtual, udp_multicast, pcan, ...", "name", None, None),
    "channel": ("CAN channel: can0, a virtual channel name, a udp_multicast group", "name", None, None),
    "bitrate": ("CAN bit rate", "bit/s", 10000, 8000000),
    "dbc_file": ("CAN database ('' = config/eha_rig.dbc)", "path", None, None),
    "encoder_period": ("nominal encoder sample period (estimator step)", "s", 1e-5, 1.0),
    "velocity_source": ("x2 from: estimator (on x1) | encoder (its velocity signal)", "enum", None, None),
    "velocity_bandwidth_hz": ("velocity estimator natural frequency", "Hz", 0.1, 5000.0),
    "sensor_timeout": ("encoder/pressures older than this: no state, 0 mA", "s", 1e-4, 10.0),
    "silence_timeout": ("no frame at all for this long: reopen the bus (0 = never)", "s", 0.0, 3600.0),
    "send_timeout": ("bus.send timeout", "s", 0.0, 1.0),
    "send_error_limit": ("consecutive send errors treated as bus-off", "-", 1, 100000),
    "reopen_backoff": ("first wait before reopening the bus", "s", 1e-3, 60.0),
    "reopen_backoff_max": ("reopen back-off doubles up to this", "s", 1e-3, 600.0),
    "stamp_max_skew": ("frame timestamps further from the system clock are replaced", "s", 1e-3, 1e6),
    "neutral_frames": ("0 mA / enable 0 frames sent at shutdown", "-", 0, 1000),
    "rx_buffer_bytes": ("kernel receive buffer of socket buses (0 = system default)", "bytes", 0, 1 << 30),
    "rt_priority": ("SCHED_FIFO priority of the CAN I/O child process, 0 = normal", "-", 0, 98),
    "chain_rt_priority": ("./eha.sh run --mode can: rt_priority given to dob_node and controller_node", "-",
                          0, 98),
    **NICE,
    **CPU_DMA,
    "io_process": ("CAN I/O in a child process (not for the in-process virtual bus)", "bool", None, None),
    "chain_io": ("composed: the chain's thread receives the frames, answers them and sends VALVE_CMD itself "
                 "(no I/O child; the guard's watchdog then runs with that thread, the driver's if it stalls)",
                 "bool", None, None),
    "tx_phase_lock": ("VALVE_CMD deadlines follow the ENCODER frames", "bool", None, None),
    "tx_offset": ("locked: VALVE_CMD this long after each encoder frame", "s", 0.0, 1.0),
    "tx_phase_gain": ("locked: fraction of the phase error corrected per frame", "-", 0.0, 1.0),
    "pair_timeout": ("an encoder sample waits this long for its PRESSURES frame, then goes with the latest", "s",
                     0.0, 0.001),
    "sample_clock": ("state stamps = ENCODER sample instants recovered from the arrivals (else the arrivals)",
                     "bool", None, None),
    "sample_clock_window": ("ENCODER frames whose arrivals bound the recovered sample grid", "-", 1, 100000),
    "sample_clock_resync": ("an ENCODER frame later than this behind the sample grid restarts the grid", "s",
                            1e-4, 1.0),
    "watchdog_timeout": ("no fresh valve command for this long -> 0 mA", "s", 1e-4, 10.0),
    "current_limit": ("applied |u| clamp", "mA", 0.0, 100.0),
    "stroke_limit": ("|x1| beyond this latches a safe stop (0 = off)", "m", 0.0, 10.0),
    "stroke_hysteresis": ("after a clear, retract only until this far inside the limit", "m", 0.0, 1.0),
    **NODE_COMMON,
    "duration": ("run length after the first state, 0 = until stopped", "s", 0.0, 1e6),
    "min_state_subscribers": ("/eha/state is published once it has this many subscribers", "-", 0, 100),
    "wait_for_recorder": ("... and the recorder's ready flag (/eha/recorder/ready)", "bool", None, None),
    "wait_for_answers": ("start gate: ... and DOB, controller and reference have announced on /eha/ready "
                         "(eha.sh run: true)", "bool", None, None),
    **{CAN_NAME_PREFIX + k: (f"DBC name for {k} ('' = absent)", "name", None, None) for k in CAN_NAME_KEYS},
}

LIVE = {
    "host": ("address the Foxglove WebSocket server binds to (127.0.0.1: this machine only)", "address", None, None),
    "port": ("its TCP port (0 = any free one, printed)", "-", 0, 65535),
    "poll_period": ("take what every topic queued this often, then send it", "s", 1e-3, 1.0),
    "backlog": ("messages buffered per client; the oldest is dropped when a client falls behind", "-", 16, 1 << 20),
    "summary_path": ("write a JSON summary here at exit ('' = none)", "path", None, None),
    **NICE,
}

CHAIN: dict[str, Spec] = {
    "members": ("nodes held in this process: plant_node | can_bridge_node, dob_node, controller_node "
                "[, reference_node] [, recorder_node]", "names", None, None),
    "rt_priority": ("realtime: SCHED_FIFO priority of all the process's threads, 0 = normal scheduling "
                    "(the members' own rt_priority is not used)", "-", 0, 98),
    **NICE,
    **CPU_DMA,
    "summary_path": ("write a JSON summary here at exit ('' = none)", "path", None, None),
    "fault_inject": ("test of the fault path: 'dob_node:N' or 'controller_node:N': that member's step raises once "
                     "it answered N samples ('' = none)", "-", None, None),
}

CHAIN_SOURCES = ("plant_node", "can_bridge_node")  # the member that reads the actuator and writes its valve
CHAIN_REQUIRED = ("dob_node", "controller_node")
CHAIN_OPTIONAL = ("reference_node", "recorder_node")  # the recorder last: it closes the bag after the others


def check_members(members: list[str]) -> list[str]:
    """chain_node's members in chain order (source, DOB, controller, reference); ValueError with the reason."""
    known = CHAIN_SOURCES + CHAIN_REQUIRED + CHAIN_OPTIONAL
    bad = [m for m in members if m not in known]
    if bad:
        raise ValueError(f"chain_node: members {bad} are not chain nodes ({', '.join(known)})")
    if len(set(members)) != len(members):
        raise ValueError(f"chain_node: members {members} name a node twice")
    sources = [m for m in members if m in CHAIN_SOURCES]
    if len(sources) != 1 or any(m not in members for m in CHAIN_REQUIRED):
        raise ValueError(f"chain_node: members {members} must hold one of {' | '.join(CHAIN_SOURCES)} and "
                         f"{', '.join(CHAIN_REQUIRED)}")
    return [m for m in known if m in members]


NODE_SPECS: dict[str, dict[str, Spec]] = {
    "plant_node": PLANT, "dob_node": DOB, "controller_node": CONTROLLER, "reference_node": REFERENCE,
    "recorder_node": RECORDER, "can_bridge_node": CAN_BRIDGE, "live_node": LIVE, "chain_node": CHAIN}
