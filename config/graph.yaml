# The onboard graph started by `mfdi launch` (one process per node) and by
# launch/mfdi.launch.py on ROS-native installs. Parameters: mfdi.yaml; `parameters:` below
# override it per node (as do `mfdi launch --set NODE.PARAM=VALUE` and `--fault`). Every node is
# a managed (lifecycle) node: `mfdi launch` configures them all, then activates them all
# (`--target-state inactive|unconfigured` stops earlier; `mfdi lifecycle` drives them by hand).
params_file: mfdi.yaml
namespace: ""
env: {}
nodes:
  - {name: mfdi_model_lf, executable: model_server, parameters: {fidelity: lf}}
  - {name: mfdi_model_hf, executable: model_server, parameters: {fidelity: hf}}
  - {name: mfdi_model_hf_2, executable: model_server, parameters: {fidelity: hf}}
  - {name: mfdi_diagnosis, executable: diagnosis}
  - {name: mfdi_compression, executable: compression}
  - {name: mfdi_ema_simulator, executable: ema_simulator}
  - {name: mfdi_fault_monitor, executable: fault_monitor}
