"""Output places checked before any work starts, and the leftovers of killed processes cleaned up.

Temp files and folders carry the writer's pid (`.NAME.PID.XXXX.tmp`, `.staging-PID-XXXX`), so a later run
removes those of dead processes and leaves a running one's alone.
"""

import errno
import os
import re
import shutil
import tempfile


class OutputError(ValueError):
    """An output path that cannot be written; the message names it and says why."""


def _probe(folder, what):
    """Create and remove a file in `folder`: the only test that also catches read-only mounts and /proc."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise OutputError("%s: cannot write in %s (%s)" % (what, folder, err.strerror or err)) from None


def check_output_dir(path, what="output folder"):
    """`path` is a folder files can be written in, or can be made (its nearest existing ancestor is a writable
    folder); nothing is created."""
    path = os.path.abspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutputError("%s %s: exists and is not a folder" % (what, path))
    existing = path
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise OutputError("%s %s: %s is a file, not a folder" % (what, path, existing))
    _probe(existing, "%s %s" % (what, path))


def check_output_file(path, what="output file"):
    """`path` can be (re)placed: its folder exists and is writable, and it is not itself a folder."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise OutputError("%s %s: is a folder" % (what, path))
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise OutputError("%s %s: %s is a file, not a folder" % (what, path, folder))
    if not os.path.isdir(folder):
        raise OutputError("%s %s: folder %s does not exist" % (what, path, folder))
    _probe(folder, "%s %s" % (what, path))


def pid_alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except OSError as err:
        return err.errno == errno.EPERM  # alive, someone else's
    return True


def remove_stale(folder, pattern):
    """Remove the entries of `folder` whose name matches regex `pattern` (with a group `pid`) and whose process is
    dead; returns their names."""
    regex = re.compile(pattern)
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in sorted(names):
        match = regex.match(name)
        if not match or pid_alive(int(match.group("pid"))):
            continue
        path = os.path.join(folder, name)
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.unlink(path)
            removed.append(name)
        except OSError:
            pass
    return removed


TEMP_FILE = r"^\..+\.(?P<pid>\d+)\.[^.]+\.tmp$"  # saveset.temp_path (mapio.atomic_path), EkfSlam.save
STAGING_DIR = r"^\.staging-(?P<pid>\d+)-"  # outputs.write_results
