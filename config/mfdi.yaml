# Parameters of the mfdi onboard nodes (ROS 2 params file: --params-file config/mfdi.yaml).
# Node names are those of config/graph.yaml; every value is validated by the node at start-up
# and at run time (an invalid value is rejected with the reason; one given at start-up makes the
# managed node's configure fail with that reason).
/**:
  ros__parameters:
    diagnostic_updater.period: 1.0       # s between /diagnostics publications
    map_path: ""                          # encoding map file; "" = the packaged default map

mfdi_ema_simulator:
  ros__parameters:
    fault: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # injected k (friction, backlash, sc A/B/C, ecc, ecc phase)
    manoeuvre: default                    # diagnostic manoeuvre (name or key, e.g. default@1)
    fidelity: hf                          # the model that plays the actuator
    unit_path: ""                         # EMA parameter YAML of the simulated unit; "" = nominal
    period_s: 0.0                         # 0 = run only on ~/run_manoeuvre (std_srvs/Trigger)
    start_delay_s: 2.0
    max_manoeuvres: 0                     # 0 = no limit
    rate_factor: 1.0                      # 1 = real time, 10 = ten times faster, 0 = unpaced
    noise_std: 0.0                        # A, sensor noise on the currents
    seed: -1                              # -1 = fresh noise every manoeuvre
    realisation: -1                       # -1 = an independent switching realisation per manoeuvre
    chunk_size: 50                        # samples per StatorCurrents message
    wait_for_subscriber_s: 5.0

mfdi_compression:
  ros__parameters:
    unit_path: ""                         # the unit's calibrated YAML (mfdi calibrate): its map
                                          # and healthy baseline; "" = nominal (give every node
                                          # the same: signals of another unit are refused)
    subtract_baseline: false              # true: subtract the unit's healthy baseline before
                                          # the map (as mfdi diagnose --subtract-baseline); set
                                          # the same on mfdi_diagnosis
    chunk_timeout_s: 2.0                  # drop a manoeuvre with missing chunks after this
    max_pending: 8
    warn_hold_s: 10.0

mfdi_model_lf:
  ros__parameters:
    fidelity: lf
    service_name: ""                      # "" = /mfdi/model/<fidelity>/evaluate; one name per
                                          # instance (e.g. /mfdi/model/hf_1/evaluate) to share load
    unit_path: ""                         # the unit's calibrated YAML (mfdi calibrate); "" = nominal;
                                          # map_path must then be its map (<stem>.map.json)
    max_batch: 512

mfdi_model_hf:
  ros__parameters:
    fidelity: hf
    service_name: ""
    unit_path: ""
    max_batch: 512

mfdi_model_hf_2:                          # a second HF server on its own name: the local
  ros__parameters:                        # stage's batches are split over both (2 cores)
    fidelity: hf
    service_name: /mfdi/model/hf_2/evaluate
    unit_path: ""
    max_batch: 512

mfdi_diagnosis:
  ros__parameters:
    method: nm-mfei                       # nm-mfei | mfei | ego
    budget: 40.0                          # HF-equivalent evaluations of the global stage (with
                                          # the batched kernel 30 bought 33 iterations, 40 buys
                                          # 47 as 30 did before: docs/speed.md, "The defaults")
    seed: 0
    costs: [0.0]                          # relative LF, HF cost per call; [0.0] = measured
    max_wall_s: 110.0                     # stop a diagnosis after this long; 0 = no limit
    services.lf: /mfdi/model/lf/evaluate
    services.hf: /mfdi/model/hf/evaluate
    # several model_server instances per fidelity, each on its own service name: a batch is split
    # across them concurrently (a failed share goes to another); [""] = only services.<fid>
    pools.lf: [""]
    pools.hf: [/mfdi/model/hf/evaluate, /mfdi/model/hf_2/evaluate]
    q: 1                                  # candidates per iteration (1 = the paper; 2-4 with a pool)
    charge_decisions: true                # measured costs include the loop's decision time
                                          # (mfdi_core.bayes.loop): the budget bounds the global
                                          # stage's wall time; with the full-signal local stage
                                          # as accurate, 3.6 s instead of 11 s outside the models
                                          # (docs/identification.md, "In the ROS graph")
    local_stage: full                     # Gauss-Newton after the global stage on every sample of
                                          # I and the phases (reassembled from StatorCurrents; the
                                          # map's values if they did not arrive): k_std, 95 %
                                          # interval, adequacy; map = on the map's values; none =
                                          # the paper alone
    local_budget: 800                     # HF runs of the local stage (300: about half the
                                          # wall time, friction and backlash as accurate, the
                                          # short circuits and eccentricity 3-14x worse:
                                          # docs/identification.md, "What sets the wall time")
    sensor_noise: 0.02                    # A, current-sensor noise of the actuator
    unit_path: ""                         # the unit's calibrated YAML: its map, sensor noise
                                          # (replaces sensor_noise) and model discrepancy (added
                                          # to the local stage's noise); "" = nominal
    subtract_baseline: false              # true: subtract its healthy baseline from the raw
                                          # currents instead (as mfdi diagnose
                                          # --subtract-baseline; set the same on mfdi_compression)
    fuse_manoeuvres: 1                    # diagnose the latest M manoeuvres together (1 = alone)
    queue_depth: 1                        # complete manoeuvres waiting for the diagnosis; a full
                                          # queue skips its oldest waiting one (counted in
                                          # "mfdi_diagnosis: queue", docs/load.md)
    skip_log_period_s: 10.0               # WARN line about skips at most this often
    timeouts.base_s: 2.0                  # model call timeout = base + n_vectors * per_vector
    timeouts.lf_per_vector_s: 5.0
    timeouts.hf_per_vector_s: 30.0
    timeouts.discovery_s: 1.0             # wait this long for an undiscovered model service
    # /diagnostics level per fault mode: WARN when the 95 % lower bound >= warn, ERROR when it is
    # >= error (> 1 = never; the eccentricity phase is not a severity); with local_stage none the
    # point estimate decides
    thresholds.max_interval_width: 0.5    # wider 95 % interval: "not identifiable"
    thresholds.adequacy_p_value: 0.001    # "<prefix>: model adequacy" WARN below this p-value
    thresholds.warn: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]
    thresholds.error: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0]
    status_prefix: mfdi
    warn_hold_s: 10.0

mfdi_fault_monitor:
  ros__parameters:
    status_prefix: mfdi
    log_file: ""
    print: true
