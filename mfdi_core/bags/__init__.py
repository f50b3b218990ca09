"""The recorded-data room: bags of stator currents, and what is done with recorded manoeuvres.

* ``rosbag.py`` — the rosbag2 MCAP file format: types, atomic writer, checking reader (rosbags).
* ``bagfile.py`` — ``StatorCurrents`` in bags: chunks read and written, the profile of chunks
  that name none, replay conversion of the published contract.
* ``csvimport.py`` — bench CSV logs to StatorCurrents chunks.
* ``stream.py`` — chunking a manoeuvre and reassembling it (:class:`~stream.ManoeuvreAssembler`).
* ``intake.py`` — the one manoeuvre intake (:class:`~intake.ManoeuvreIntake`): chunks in,
  complete manoeuvres with the values of every observation (after the unit's baseline), or
  rejections with their reasons, out; used by the nodes and the bag commands alike.
* ``manoeuvres.py`` — the manoeuvres of a bag through the intake, good and bad.
* ``info.py`` — a bag's summary (``mfdi bag info``).
* ``diagnosis.py`` — offline diagnosis of a bag (the Diagnoser on recorded manoeuvres).
* ``calibration.py`` — a unit calibrated from the healthy manoeuvres of bags.
* ``commands.py`` — the command line: ``diagnose --bag``, ``calibrate --bag``, and the
  arguments of ``bag info`` / ``bag from-csv``.

Importing this package imports none of its modules (``rosbags`` loads only when used).
"""
