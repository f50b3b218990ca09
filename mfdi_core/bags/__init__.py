"""The recorded-data room: rosbag2 MCAP files, CSV import, manoeuvre streaming and assembly.

* ``bagfile.py`` — read/write rosbag2 MCAP bags of ``mfdi_msgs`` messages (rosbags + mcap).
* ``csvimport.py`` — bench CSV logs to StatorCurrents chunks.
* ``stream.py`` — chunking a manoeuvre and reassembling it (:class:`~stream.ManoeuvreAssembler`).
* ``commands.py`` — the ``bag info``, ``bag from-csv`` and ``diagnose --bag`` sub-commands.

Importing this package imports none of its modules (``rosbags`` loads only when used).
"""
