"""Starts ``accelgw run`` processes that are already past their imports (the crash test).

A daemon start costs 3-6 s on a loaded machine, most of it importing numpy, scipy and canopen.
The crash test starts the daemon once per kill, so this process does those imports once and
forks one child per daemon: each child is a process of its own that runs
``gateway.cli.main(["run", ...])`` exactly as the ``accelgw`` script does, with its stdout and
stderr in files, and dies by the test's SIGKILL like any daemon.

Protocol on stdin/stdout, one JSON object per line, one request at a time (so this process
has a single thread and forks safely):

- ``{"start": [ARGS...], "stdout": PATH, "stderr": PATH}`` -> ``{"pid": PID}``
- ``{"wait": PID}`` -> ``{"pid": PID, "status": CODE}`` once the child ended (blocks); CODE is
  the exit code, or minus the signal number that ended it (as subprocess reports it).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

import gateway.commands.run
import gateway.control
import gateway.operations
import gateway.service
from gateway import cli

_PRELOADED = (gateway.commands.run, gateway.control, gateway.operations, gateway.service)


def _child(request: dict[str, Any]) -> None:
    """In the forked child: the daemon's output to its files, then the command; never returns."""
    code = 1
    try:
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
            target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(target, fd)
            os.close(target)
        try:
            code = cli.main(list(request["start"]))
        except SystemExit as leaving:
            code = leaving.code if isinstance(leaving.code, int) else 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def main() -> int:
    for line in sys.stdin:
        request = json.loads(line)
        if "start" in request:
            pid = os.fork()
            if pid == 0:
                _child(request)
            reply: dict[str, Any] = {"pid": pid}
        else:
            pid, status = os.waitpid(int(request["wait"]), 0)
            code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            reply = {"pid": pid, "status": code}
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
