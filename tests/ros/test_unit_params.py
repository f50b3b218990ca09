"""``unit_path`` on every node: real nodes, real messages; the unit's parameters reach the
simulation, a map of other parameters is refused (configure fails with the reason)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mfdi_msgs.msg import StatorCurrents
from mfdi_msgs.srv import EvaluateModel
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from mfdi_core.ema import default_parameters, parameter_hash, simulate
from mfdi_ros.testing import Collector, StandInMap, activated, spin_until
from mfdi_ros.topics import MODEL_SERVICE, STATOR_CURRENTS, STATOR_CURRENTS_QOS

NOM = default_parameters()
#: A unit 4 % stronger in back-EMF and 8 % higher in Coulomb friction than nominal.
UNIT = dataclasses.replace(NOM, ke0=NOM.ke0 * 1.04, fd0=NOM.fd0 * 1.08)


@pytest.fixture
def unit_yaml(tmp_path):
    p = tmp_path / "unit.yaml"
    UNIT.to_yaml(p)
    return p


@pytest.fixture
def probe(ros_context):
    node = __import__("rclpy").create_node("probe_unit", context=ros_context)
    yield node
    node.destroy_node()


def test_ema_simulator_plays_the_unit_of_unit_path(ros_context, probe, unit_yaml):
    from mfdi_ros.ema_simulator import EmaSimulatorNode

    node = activated(EmaSimulatorNode(context=ros_context, parameter_overrides=[
        Parameter("fidelity", value="lf"), Parameter("rate_factor", value=0.0),
        Parameter("chunk_size", value=100), Parameter("unit_path", value=str(unit_yaml)),
        Parameter("realisation", value=3)]))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    got = Collector()
    probe.create_subscription(StatorCurrents, STATOR_CURRENTS, got, STATOR_CURRENTS_QOS)
    cli = probe.create_client(Trigger, "/mfdi_ema_simulator/run_manoeuvre")
    try:
        assert spin_until(ex, cli.service_is_ready, 5)
        assert not node.set_parameters([Parameter("unit_path", value="")])[0].successful
        fut = cli.call_async(Trigger.Request())
        assert spin_until(ex, fut.done, 5) and fut.result().success
        assert spin_until(ex, lambda: len(got.msgs) >= 12, 30)
        i_pub = np.concatenate([np.asarray(m.equivalent_current) for m in got.msgs[:12]])
        unit = simulate(np.zeros(7), "lf", params=UNIT, realisation=3).current
        nominal = simulate(np.zeros(7), "lf", realisation=3).current
        assert np.max(np.abs(i_pub - unit)) < 1e-3          # float32 on the wire
        assert np.sqrt(np.mean((i_pub - nominal) ** 2)) > 0.05
    finally:
        node.close()
        ex.shutdown()
        node.destroy_node()


def test_model_server_serves_the_unit_and_refuses_a_map_of_other_parameters(
        ros_context, probe, unit_yaml):
    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi.identifiability import ObservedModel
    from mfdi_ros.model_server import ModelServerNode

    overrides = [Parameter("fidelity", value="lf"), Parameter("warm_up", value=False),
                 Parameter("unit_path", value=str(unit_yaml))]
    # the packaged map is built with the nominal set: configure fails, one clear line
    with pytest.raises(RuntimeError, match="configure failed: ValueError: parameter mismatch"):
        activated(ModelServerNode(encoding_map=load_default_map(), context=ros_context,
                                  parameter_overrides=overrides))
    m = StandInMap()
    m.params_hash = parameter_hash(UNIT)  # a map built with the unit's parameters
    node = activated(ModelServerNode(encoding_map=m, context=ros_context,
                                     parameter_overrides=overrides))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    cli = probe.create_client(EvaluateModel, MODEL_SERVICE["lf"])
    try:
        assert spin_until(ex, cli.service_is_ready, 5)
        K = np.zeros((1, 7))
        K[0, 0] = 0.2
        fut = cli.call_async(EvaluateModel.Request(k=list(K.ravel()), map_id=m.map_id,
                                                   realisations=[]))
        assert spin_until(ex, fut.done, 30) and fut.result().success
        served = np.asarray(fut.result().values)
        unit = ObservedModel(m, "lf", params=UNIT, workers=1)(K, [0])[0]
        nominal = ObservedModel(m, "lf", workers=1)(K, [0])[0]
        np.testing.assert_allclose(served, unit, atol=1e-9)
        assert np.max(np.abs(served - nominal)) > 0.05
        # a request stating another unit is refused, and counted; its own unit is served
        for stated, ok in (("0" * 64, False), (parameter_hash(UNIT), True)):
            fut = cli.call_async(EvaluateModel.Request(k=list(K.ravel()), map_id=m.map_id,
                                                       parameter_hash=stated))
            assert spin_until(ex, fut.done, 30) and fut.result().success is ok
        assert node.refused_unit == 1 and node.parameter_hash == parameter_hash(UNIT)
    finally:
        ex.shutdown()
        node.destroy_node()


BENCH_UNIT = "config/units/bench_unit.yaml"


def _bench_manoeuvre(i: int = 0):
    from mfdi_core.bags.manoeuvres import bag_manoeuvres

    return bag_manoeuvres("bags/bench_unit").complete[i]


@pytest.mark.parametrize("subtract", [False, True])
def test_compression_subtracts_the_units_healthy_baseline_only_when_told(ros_context, probe,
                                                                         subtract):
    """unit_path on the compression node: the unit's map; its healthy baseline is *not*
    subtracted by default (as ``mfdi diagnose``), and is with ``subtract_baseline: true`` (a
    manoeuvre of another profile then rejected with the baseline's reason); the next manoeuvre
    passes either way; ``/diagnostics`` says which."""
    from diagnostic_msgs.msg import DiagnosticArray
    from mfdi_msgs.msg import CompressedSignal

    from mfdi_core.bags.stream import chunk_signal
    from mfdi_core.fdi.unit import load_unit
    from mfdi_ros.compression import CompressionNode
    from mfdi_ros.node_common import chunk_to_msg
    from mfdi_ros.testing import statuses
    from mfdi_ros.topics import COMPRESSED, COMPRESSED_QOS, DIAGNOSTICS, DIAGNOSTICS_QOS

    unit = load_unit(BENCH_UNIT)
    assert unit.baseline is not None                        # the unit has one to subtract
    node = activated(CompressionNode(context=ros_context, parameter_overrides=[
        Parameter("unit_path", value=BENCH_UNIT),
        Parameter("diagnostic_updater.period", value=0.2)]
        + ([Parameter("subtract_baseline", value=True)] if subtract else [])))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    pub = probe.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    out, diags = Collector(), Collector()
    probe.create_subscription(CompressedSignal, COMPRESSED, out, COMPRESSED_QOS)
    probe.create_subscription(DiagnosticArray, DIAGNOSTICS, diags, DIAGNOSTICS_QOS)
    man = _bench_manoeuvre()
    arrays = dict(equivalent_current=man.equivalent_current, phase_a=man.phase_currents[:, 0],
                  phase_b=man.phase_currents[:, 1], phase_c=man.phase_currents[:, 2],
                  position_command=man.position_command, position=man.position)
    chirp = {k: np.resize(v, 2000) for k, v in arrays.items()}
    status = "mfdi_compression: compression"
    try:
        assert node.map.map_id == unit.encoding_map.map_id
        assert (node.baseline is not None) is subtract
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 5)
        for chunks in (chunk_signal(chirp, 100, manoeuvre_id=1, manoeuvre="chirp@1",
                                    sample_rate_hz=2000.0),
                       chunk_signal(arrays, 100, manoeuvre_id=2, manoeuvre="default@1",
                                    sample_rate_hz=2000.0)):
            for c in chunks:
                pub.publish(chunk_to_msg(c))
                ex.spin_once(timeout_sec=0)
        assert spin_until(ex, lambda: len(out.msgs) >= 1, 10)
        assert [m.manoeuvre_id for m in out.msgs] == [2] and node.rejected_manoeuvres == 1
        sent = np.asarray(man.equivalent_current, np.float32).astype(float)  # float32 on the wire
        plain = unit.encoding_map.transform(sent)
        corrected = unit.encoding_map.transform(sent - unit.baseline.discrepancy["current"])
        assert np.max(np.abs(corrected - plain)) > 0.05      # the two are told apart
        np.testing.assert_allclose(np.asarray(out.msgs[0].values),
                                   corrected if subtract else plain, atol=1e-9)
        assert spin_until(ex, lambda: status in statuses(diags.msgs), 5)
        values = {kv.key: kv.value for kv in statuses(diags.msgs)[status].values}
        assert values["subtract_baseline"] == str(subtract)
        assert (values["healthy_baseline"] == "none") is not subtract
        if subtract:
            assert spin_until(ex, lambda: "baseline is of manoeuvre 'default'" in getattr(
                statuses(diags.msgs).get(status), "message", ""), 5)
    finally:
        ex.shutdown()
        node.destroy_node()


@pytest.mark.parametrize("subtract", [False, True])
def test_diagnosis_node_takes_the_units_map_noise_and_baseline_policy(ros_context, subtract):
    """unit_path on the diagnosis node: the unit's map and calibrated sensor noise; by default
    the raw currents are kept as recorded and the unit's model discrepancy is added to the
    local stage's noise (as ``mfdi diagnose``: the same per-value sd); with
    ``subtract_baseline: true`` they are baseline-corrected and the baseline's variance is in
    the noise instead."""
    from mfdi_core.bags.stream import local_values
    from mfdi_core.ema.noise_model import NoiseModel
    from mfdi_core.fdi import in_process_local_stage
    from mfdi_core.fdi.unit import load_unit
    from mfdi_ros.diagnosis import DiagnosisNode

    unit = load_unit(BENCH_UNIT)
    node = activated(DiagnosisNode(context=ros_context, parameter_overrides=[
        Parameter("unit_path", value=BENCH_UNIT)]
        + ([Parameter("subtract_baseline", value=True)] if subtract else [])))
    try:
        assert node.map.params_hash == parameter_hash(unit.params)
        # the calibration's uncertainty in the covariance, as mfdi diagnose --params
        for full in (True, False):
            share = node.local_stage(full=full).calibration
            assert share.uncertainty.names == unit.calibration_uncertainty.names
            np.testing.assert_array_equal(share.uncertainty.covariance,
                                          unit.calibration_uncertainty.covariance)
            assert share.params == unit.params
        noise = node.local_stage(full=True).noise
        assert noise.sensor_sd == unit.sensor_sd
        obs = node.full_observation
        cli = in_process_local_stage(obs, params=unit.params, sensor_sd=unit.sensor_sd,
                                     baseline_share=unit.baseline.share if subtract else 0.0,
                                     discrepancy=None if subtract else unit.discrepancy).noise
        chans = ["current" if c == "current" else "phase" for c in obs.channels]
        np.testing.assert_allclose(noise.value_sd(chans), cli.value_sd(chans), rtol=1e-12)
        if subtract:
            assert noise.baseline_share == unit.baseline.share
            assert not hasattr(noise, "discrepancy_var")
        else:
            assert noise.baseline_share == 0.0
            assert dict(noise.discrepancy_var) == {
                c: unit.discrepancy.variance[c] for c in obs.channels}
            plain = NoiseModel(sensor_sd=unit.sensor_sd).value_sd(chans) ** 2
            pooled = {k: np.mean([v for c, v in unit.discrepancy.variance.items()
                                  if c in obs.channels and (c == "current") == (k == "current")])
                      for k in set(chans)}
            np.testing.assert_allclose(noise.value_sd(chans) ** 2,
                                       plain + np.array([pooled[k] for k in chans]))
            assert min(pooled.values()) > 0                 # the bench unit has one
        man = _bench_manoeuvre(1)
        node._keep_raw([man])
        want = unit.baseline.correct(man) if subtract else man
        np.testing.assert_allclose(node._raw[man.manoeuvre_id],
                                   local_values(want, node.full_observation))
        assert not node.set_parameters([Parameter("unit_path", value="")])[0].successful
        assert not node.set_parameters([Parameter("subtract_baseline",
                                                  value=not subtract)])[0].successful
    finally:
        node.close()
        node.destroy_node()


def test_diagnosis_node_reports_against_the_units_zero_point(ros_context, tmp_path):
    """A unit whose calibration measured its zero of the fault laws: the diagnosis node's local
    stage carries it (the Diagnoser then reports friction and backlash against it, as ``mfdi
    diagnose --params``); a side-car without one, or ``subtract_baseline`` (the zero was read
    without subtraction), leaves the model's zero."""
    import json
    import shutil

    from mfdi_core.fdi.unit import unit_files
    from mfdi_core.fdi.zero_point import FaultZeroPoint
    from mfdi_ros.diagnosis import DiagnosisNode

    src = unit_files(BENCH_UNIT)
    dst = unit_files(tmp_path / "unit.yaml")
    shutil.copy(BENCH_UNIT, tmp_path / "unit.yaml")
    shutil.copy(src["map"], dst["map"])
    side = json.loads(src["calibration"].read_text(encoding="utf-8"))
    zero = FaultZeroPoint(zero={"friction": 0.002, "backlash": 0.027},
                          sd={"friction": 0.009, "backlash": 0.012}, friction_gain=9.0)
    side["zero_point"] = zero.to_dict()
    dst["calibration"].write_text(json.dumps(side), encoding="utf-8")
    for path, want, subtract in ((str(tmp_path / "unit.yaml"), zero, False),
                                 (str(tmp_path / "unit.yaml"), None, True),
                                 (BENCH_UNIT, None, False)):
        node = activated(DiagnosisNode(context=ros_context, parameter_overrides=[
            Parameter("unit_path", value=path), Parameter("subtract_baseline", value=subtract)]))
        try:
            assert node.local_stage(full=True).zero_point == want
            assert node.local_stage(full=False).zero_point == want
        finally:
            node.close()
            node.destroy_node()
