"""accelgw drivers: channel sources, scale-factor stores and simulated devices (no fdir).

Modules, one job each:

- ``sample``: the :class:`~drivers.sample.Sample` record every source delivers,
  ``Sample(t, raw[n], present[n], seq, status)``.
- ``source``: :class:`~drivers.source.SampleSource`, the base of both sources: one
  ``read(timeout)`` over one bounded drop-oldest queue, counters of one shape.
- ``device_profile`` and ``accelerometer.eds``: the accelerometer's CANopen device profile.
- ``assembly``: the cycle assembly, pure (SYNC and TPDO1 frames in, samples out: counter
  echo, deadlines, late, missing and duplicate answers), used live and by ``accelgw replay``.
- ``canopen_source``: nine channels over CANopen on any python-can bus (SYNC producer or
  follower, the assembly under a lock, boot-up handling), with its ``canopen_config``,
  ``canopen_counters`` and the heartbeat and NMT supervision of ``supervision``; ``can_bus``
  opens a python-can bus and recovers an interface.
- ``sdo_store``: scale factor and bias in the nodes' object dictionaries over SDO.
- ``simulated_node``: simulated nodes (canopen LocalNodes from the same EDS) and a rig of nine.
- ``slcan``: the source over an slcan serial adapter, and a simulated adapter on a pty.
- ``serial_protocol``, ``serial_source``, ``simulated_board``: the serial acquisition board's
  protocol, its pyserial reader, and a simulated board on a pty.
- ``file_store`` (with ``atomic``): scale factors of serial channels in an atomically written
  file.
- ``calibration``: the :class:`~drivers.calibration.Calibration` record and the store
  interface; ``errors``: the exception tree; ``testing``: a leak check for tests.
"""
