"""DICOM peers on loopback for the test scripts: Orthanc (Debian's /usr/sbin/Orthanc),
started on free ports with its REST API, and the helpers around it.

A peer program that is missing skips the test (exit 77), unless CI=true, where it fails
(scripts/setup.sh installs it).
"""
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

SKIP = 77


def need(prog):
    """The path of `prog`, or skip (exit 77) / fail under CI=true."""
    path = shutil.which(prog)
    if path:
        return path
    if os.environ.get("CI") == "true":
        print("FAIL: %s is missing and CI is true (scripts/setup.sh installs it)" % prog)
        sys.exit(1)
    print("skip: %s is missing" % prog)
    sys.exit(SKIP)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, seconds=20):
    t0 = time.time()
    while time.time() - t0 < seconds:
        try:
            with socket.create_connection(("127.0.0.1", port), 0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError("nothing listens on port %d" % port)


class Orthanc:
    """Orthanc on loopback (AE title ORTHANC) taking C-STORE from CT4D@127.0.0.1 only."""

    def __init__(self, folder, lua=None):
        self.http, self.dicom = free_port(), free_port()
        os.makedirs(folder, exist_ok=True)
        cfg = {"Name": "ct4d-test", "HttpPort": self.http, "DicomPort": self.dicom, "DicomAet": "ORTHANC",
               "StorageDirectory": os.path.join(folder, "storage"), "IndexDirectory": os.path.join(folder, "index"),
               "Plugins": [], "RemoteAccessAllowed": False, "AuthenticationEnabled": False,
               "DicomCheckCalledAet": True, "DicomAlwaysAllowStore": False, "DicomCheckModalityHost": True,
               "DicomModalities": {"ct4d": ["CT4D", "127.0.0.1", 104]}, "HttpServerEnabled": True,
               "LuaScripts": [lua] if lua else []}
        path = os.path.join(folder, "orthanc.json")
        with open(path, "w") as f:
            json.dump(cfg, f)
        os.makedirs(os.path.join(folder, "log"), exist_ok=True)
        self.p = subprocess.Popen([need("Orthanc"), "--logdir=" + os.path.join(folder, "log"), path],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        while True:
            try:
                self.get("/system")
                break
            except OSError:
                if time.time() - t0 > 30 or self.p.poll() is not None:
                    raise RuntimeError("Orthanc did not start (logs in %s)" % folder)
                time.sleep(0.1)

    def node(self, name):
        """The send.nodes entry of this Orthanc under `name`."""
        return "%s=ORTHANC@127.0.0.1:%d" % (name, self.dicom)

    def get(self, path):
        with urllib.request.urlopen("http://127.0.0.1:%d%s" % (self.http, path), timeout=5) as r:
            return json.loads(r.read())

    def series_counts(self):
        """Series Instance UID -> instances, from the REST API."""
        out = {}
        for sid in self.get("/series"):
            s = self.get("/series/" + sid)
            out[s["MainDicomTags"]["SeriesInstanceUID"]] = len(s["Instances"])
        return out

    def stop(self):
        self.p.terminate()
        self.p.wait(20)
