"""Real ROS processes: a roscore on a free port, roslaunch/rosbag subprocesses, Xvfb (demo and ROS-level tests).

Each RosMaster gets its own port and ROS_HOME/ROS_LOG_DIR, so test runs never share a master or logs.
"""

import contextlib
import os
import signal
import socket
import subprocess
import tempfile
import time


def free_port():
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RosMaster:
    """A roscore on its own port; `env` is the environment every child process and the test must use."""

    def __init__(self, log_dir=None):
        self.port = free_port()
        self.home = log_dir or tempfile.mkdtemp(prefix="ros_home_")
        self.env = dict(os.environ)
        self.env.update(
            {
                "ROS_MASTER_URI": "http://127.0.0.1:%d" % self.port,
                "ROS_HOSTNAME": "127.0.0.1",
                "ROS_HOME": self.home,
                "ROS_LOG_DIR": os.path.join(self.home, "log"),
                "PYTHONUNBUFFERED": "1",
            }
        )
        self.env.pop("ROS_IP", None)
        self.processes = []
        self._core = self.spawn(["roscore", "-p", str(self.port)], "roscore")
        self._wait_for_master()

    def _wait_for_master(self, timeout=30.0):
        import rosgraph

        deadline = time.time() + timeout
        master = rosgraph.Master("/rosutil", master_uri=self.env["ROS_MASTER_URI"])
        while time.time() < deadline:
            try:
                master.getPid()
                return
            except Exception:  # noqa: BLE001 - not up yet
                time.sleep(0.2)
        raise RuntimeError("roscore on port %d did not come up; see %s" % (self.port, self.home))

    def spawn(self, argv, name):
        """Start a child process in its own process group, output to a log file under ROS_HOME."""
        log_path = os.path.join(self.home, "%s.%d.log" % (name, len(self.processes)))
        log = open(log_path, "w")
        proc = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        proc.log_path = log_path
        self.processes.append((proc, log))
        return proc

    def set_param(self, name, value):
        import rosgraph

        rosgraph.Master("/rosutil", master_uri=self.env["ROS_MASTER_URI"]).setParam(name, value)

    @staticmethod
    def stop(proc, timeout=10.0):
        stop_process_group(proc, timeout)

    def close(self):
        for proc, log in reversed(self.processes):
            self.stop(proc)
            log.close()
        self.processes = []


def stop_process_group(proc, timeout=10.0):
    """SIGINT to a child started in its own session, SIGKILL after timeout [s]."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def init_test_node(master, name="pytest_probe"):
    """rospy.init_node in this (test) process against `master`. rospy allows one init per process: reuse it."""
    import rospy

    os.environ.update({k: master.env[k] for k in ("ROS_MASTER_URI", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")})
    if not rospy.core.is_initialized():
        rospy.init_node(name, anonymous=True, disable_signals=True)
    return rospy


def wait_for(predicate, timeout, interval=0.1, what="condition"):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("timed out after %.0f s waiting for %s" % (timeout, what))


class Xvfb:
    """A virtual X display for rviz; DISPLAY in `env`."""

    def __init__(self, env, width=1280, height=960):
        self.display = ":%d" % (50 + free_port() % 400)
        self.proc = subprocess.Popen(
            ["Xvfb", self.display, "-screen", "0", "%dx%dx24" % (width, height), "-nolisten", "tcp"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        time.sleep(1.0)
        env["DISPLAY"] = self.display
        env["LIBGL_ALWAYS_SOFTWARE"] = "1"

    def screenshot(self, path, env):
        subprocess.run(["import", "-window", "root", path], env=env, check=True, timeout=60)

    def close(self):
        RosMaster.stop(self.proc)
