# Parameters of the cmdf_ros nodes, with their defaults. Use with
#   ros2 run cmdf_ros sensor --ros-args --params-file cmdf.yaml -r __node:=sensor_1 \
#       -p scenario:=case5.yaml -p sensor_id:=1
# or cmdf-launch SCENARIO --params-file cmdf.yaml (the launcher sets scenario, sensor_id, steps,
# seed, consensus_rounds, mode, rate, record and estimate_subscribers itself with -p, which
# take precedence over this file). Floats must be written with a dot (50.0, not 50).
# Matrices never go here: they stay in the scenario file.
# Parameter files match node names exactly (or '/**' for all), so the sensors' parameters
# (sensor_1, sensor_2, ...) sit under '/**'; the plant and the monitor ignore the ones they do
# not declare.
/**:
  ros__parameters:
    steps: -1                  # -1 = the scenario's steps, 0 = never stop
    ready_timeout: 60.0        # seconds to wait for the start barrier (0 = forever)
    consensus_rounds: -1       # sensors and monitor: -1 = the scenario's L
    round_deadline: -1.0       # sensors: seconds before a round completes without a neighbour
                               # (-1 = auto: the period with timing, else 2-5 s from the rounds);
                               # monitor: a dead sensor is ERROR about 1.35 x this after it dies
    estimate_subscribers: 2    # sensors: plant (lockstep) + monitor

plant:
  ros__parameters:
    seed: -1                   # -1 = the scenario's seed
    mode: lockstep             # lockstep | rate
    rate: 10.0                 # Hz in rate mode (0 = all steps at once)
    wait_for_monitor: true
    step_timeout: 30.0         # lockstep: give up when a step's estimates take longer

monitor:
  ros__parameters:
    record: ''                 # JSON Lines file, one line per step ('' = none)
    sigma_f_rtol: 1.0e-6       # reported vs analytic Sigma^f: above this, inconsistent
    silence_timeout: 5.0
    diagnostics_period: 1.0
    indices_subscribers: 0
    steady_subscribers: 0
    consistency_window: 20     # steps per truth-free consistency window (>= 3; 0 = none)
    consistency_confirm: 3     # rejecting windows in a row before WARN (and to clear it)
    identify_every: 0          # identify Q, R_i from the innovations every M steps (0 = never)
    identify_lags: 10
    identify_Q_structure: full # full | diagonal | scalar | scaled
    identify_R_structure: full # full | diagonal | scaled
    identify_history: 5000     # newest complete steps used
