"""Benchmarks behind ``accelgw bench TARGET`` and ``make bench``.

Each target is a module here with ``add_arguments(parser)`` and ``run(args) -> int``. Speed and
memory targets live here, never in timed unit tests.
"""

#: target name -> module under gateway.bench
TARGETS: dict[str, str] = {
    "fdir": "gateway.bench.campaign",
    "drivers": "gateway.bench.drivers",
    "gateway": "gateway.bench.gateway",
    "pipeline": "gateway.bench.pipeline",
    "publisher": "gateway.bench.publisher",
    "selfcal": "gateway.bench.selfcal",
    "replay": "gateway.bench.replay",
}
