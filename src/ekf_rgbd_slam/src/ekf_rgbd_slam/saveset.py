"""Sets of files saved together (a map save: PREFIX.pgm, PREFIX.yaml, PREFIX.ekf.npz): after any crash, all of one
save or all of the previous one, never a mix.

write_set writes every file to a temp file next to its target (`.NAME.PID.XXXX.tmp`), then PREFIX.manifest.json
(the sha256 of each file), then the journal `.PREFIX.journal` naming every (temp, target) pair; then it renames
and removes the journal. A process killed before the journal was complete leaves the old set; killed after it, the
journal is there and recover() (run at start and before every save) does the remaining renames. Temp files of a
dead process that no journal names are removed. check_set() compares a set with its manifest.
"""

import glob
import hashlib
import json
import os
import tempfile

from ekf_rgbd_slam import outdir

MANIFEST_SUFFIX = ".manifest.json"


def file_mode():
    """What open() would give a new file: 0666 minus the umask (map_saver's 0644 under the usual 022)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def temp_path(target):
    """A fresh temp file next to `target`, named so that recover() knows whose it is."""
    folder, name = os.path.split(os.path.abspath(target))
    fd, path = tempfile.mkstemp(prefix=".%s.%d." % (name, os.getpid()), suffix=".tmp", dir=folder)
    os.close(fd)
    return path


def _sha256(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def fsync_path(path):
    """fsync a file or folder by path: its data (or its entries) are on disk when this returns."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _journal_path(prefix):
    folder, name = os.path.split(os.path.abspath(prefix))
    return os.path.join(folder, ".%s.journal" % name)


def _replace_all(pairs, journal):
    for temp, target in pairs:
        if os.path.exists(temp):
            os.replace(temp, target)
    fsync_path(os.path.dirname(journal))
    try:
        os.unlink(journal)
    except FileNotFoundError:  # another process's recover() finished this set first
        pass


def write_set(prefix, writers):
    """writers: {suffix: write(path)}; each writes its whole file to the path it is given. Returns the targets."""
    prefix = os.path.abspath(prefix)
    recover(os.path.dirname(prefix))
    pairs = []
    try:
        for suffix, write in writers.items():
            temp = temp_path(prefix + suffix)
            pairs.append((temp, prefix + suffix))
            write(temp)
            os.chmod(temp, file_mode())
            fsync_path(temp)
        manifest = {"files": {os.path.basename(target): _sha256(temp) for temp, target in pairs}}
        temp = temp_path(prefix + MANIFEST_SUFFIX)
        pairs.append((temp, prefix + MANIFEST_SUFFIX))
        with open(temp, "w") as f:
            json.dump(manifest, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(temp, file_mode())
        journal = _journal_path(prefix)
        journal_temp = temp_path(journal)
        with open(journal_temp, "w") as f:
            json.dump({"pairs": pairs}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(journal_temp, journal)  # from here on the set is committed
    except BaseException:
        for temp, _target in pairs:
            if os.path.exists(temp):
                os.unlink(temp)
        raise
    _replace_all(pairs, journal)
    return [target for _temp, target in pairs]


def recover(folder):
    """Finish the saves a killed process committed, remove the temp files of dead processes; returns what was
    done, one line each."""
    done = []
    for journal in sorted(glob.glob(os.path.join(glob.escape(folder), ".*.journal"))):
        try:
            with open(journal) as f:
                pairs = json.load(f)["pairs"]
            _replace_all(pairs, journal)
            done.append("completed the interrupted save %s" % journal)
        except (OSError, ValueError, KeyError, TypeError) as err:
            done.append("could not complete the interrupted save %s: %s" % (journal, err))
    done += ["removed %s, left by a killed save" % name for name in outdir.remove_stale(folder, outdir.TEMP_FILE)]
    return done


def check_set(prefix):
    """The files of set `prefix` whose content differs from its manifest ([] for a consistent set)."""
    folder = os.path.dirname(os.path.abspath(prefix))
    with open(prefix + MANIFEST_SUFFIX) as f:
        manifest = json.load(f)["files"]
    return sorted(
        name
        for name, digest in manifest.items()
        if not os.path.exists(os.path.join(folder, name)) or _sha256(os.path.join(folder, name)) != digest
    )


def remove_set(prefix):
    """Delete every file of set `prefix` (the manifest last)."""
    with open(prefix + MANIFEST_SUFFIX) as f:
        names = json.load(f)["files"]
    folder = os.path.dirname(os.path.abspath(prefix))
    for name in names:
        try:
            os.unlink(os.path.join(folder, name))
        except FileNotFoundError:
            pass
    os.unlink(prefix + MANIFEST_SUFFIX)


def keep_newest(stem, keep):
    """Of the sets named STEM* (names that sort by age, oldest first), delete all but the newest `keep`."""
    manifests = sorted(glob.glob(glob.escape(stem) + "*" + MANIFEST_SUFFIX))
    for manifest in manifests[: max(0, len(manifests) - keep)]:
        remove_set(manifest[: -len(MANIFEST_SUFFIX)])
