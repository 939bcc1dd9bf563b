"""C-STORE of an export to real peers on loopback: DCMTK's storescp and Orthanc.

Usage: send_test.py CT4D_BIN [SCENARIO ...]

Every peer is started here on a free port and stopped at the end. A peer program that
is missing skips (exit 77) unless CI=true, where it fails. Scenarios:
  storescp   every instance arrives; the journal and send-status say so
  later      a finished export sent afterwards with ct4d send EXPORT --to NODE
  orthanc    Orthanc's REST API lists each series with its instance count
  down       a node that is down: queued, reported; a later retry delivers exactly once
  refuse     storescp --refuse: the same
  aet        a wrong AE title (Orthanc rejects the association); the corrected one applies to the retry
  drop       the connection cut mid-series (a proxy closes it inside an instance): the same
  instance   Orthanc refuses one instance (a Lua filter): the same
  tls        DICOM over TLS (storescp +tls): an untrusted certificate queues, the right one delivers
"""
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
from peers import SKIP, Orthanc, free_port, need, wait_port  # noqa: E402
CT4D = sys.argv[1]
NX, NY, NZ = 64, 64, 4


def write_mha(path, tags, channels=1, fill=0.0195):
    import struct
    head = ["ObjectType = Image", "NDims = 3", "BinaryData = True", "BinaryDataByteOrderMSB = False",
            "CompressedData = False", "TransformMatrix = 1 0 0 0 1 0 0 0 1", "Offset = -63 -63 -4.5",
            "CenterOfRotation = 0 0 0", "AnatomicalOrientation = RAI", "ElementSpacing = 2 2 3",
            "DimSize = %d %d %d" % (NX, NY, NZ)]
    if channels > 1:
        head.append("ElementNumberOfChannels = %d" % channels)
    head += ["%s = %s" % kv for kv in tags.items()]
    head += ["ElementType = MET_FLOAT", "ElementDataFile = LOCAL"]
    n = NX * NY * NZ * channels
    vals = [fill * (1 + 0.001 * (i % 97)) if channels == 1 else 0.01 * (i % 13) for i in range(n)]
    with open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode())
        f.write(struct.pack("<%df" % n, *vals))


def label(kind, b):
    t = {"ct4d_kind": kind, "ct4d_orientation": "HFS", "ct4d_orientation_source": "test",
         "ct4d_patient_id": "SEND-1", "ct4d_patient_name": "SEND^TEST",
         "ct4d_study_instance_uid": "1.2.826.0.1.3680043.2.1125.99.1",
         "ct4d_frame_of_reference_uid": "1.2.826.0.1.3680043.2.1125.99.2", "ct4d_study_date": "20260102"}
    if kind != "prior":
        t.update({"ct4d_bin": str(b), "ct4d_bins": "10", "ct4d_mode": "phase", "ct4d_signal": "rpm",
                  "ct4d_bin_usable": "true"})
    return t


class Work:
    """A temporary folder with two restored phases, the prior and the field of bin 3."""

    def __init__(self, name):
        self.dir = tempfile.mkdtemp(prefix="ct4d_send_%s_" % name)
        self.vols = []
        for b in (3, 6):
            p = os.path.join(self.dir, "r%d.mha" % b)
            write_mha(p, label("restored", b))
            self.vols.append(p)
        self.prior = os.path.join(self.dir, "prior.mha")
        write_mha(self.prior, label("prior", -1))
        self.dvf = os.path.join(self.dir, "dvf3.mha")
        write_mha(self.dvf, {}, channels=3)
        self.out = os.path.join(self.dir, "dicom")
        self.outbox = os.path.join(self.dir, "outbox")
        self.series = 4            # two phases, the prior, one registration object
        self.instances = 3 * NZ + 1

    retries = 1

    def ct4d(self, nodes, *args):
        cmd = [CT4D, "--device", "cpu", "--set", "send.nodes=" + nodes, "--set", "send.connect_timeout_s=3",
               "--set", "send.dimse_timeout_s=5", "--set", "send.retries=%d" % self.retries, "--set", "send.backoff_s=0.2",
               "--set", "send.calling_aet=CT4D"] + list(args)
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
        return r.returncode, r.stdout

    def export(self, nodes, node):
        return self.ct4d(nodes, "export", "--out", self.out, "--prior", self.prior, "--dvf", "3=" + self.dvf,
                         "--send", node, "--outbox", self.outbox, *self.vols)

    def retry(self, nodes):
        return self.ct4d(nodes, "send", "--retry", "--outbox", self.outbox)

    def status(self):
        r = subprocess.run([CT4D, "send-status", self.outbox, "--json"], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, timeout=60)
        assert r.returncode == 0, r.stdout
        return json.loads(r.stdout)

    def journal(self):
        with open(os.path.join(self.outbox, "journal.jsonl")) as f:
            return [json.loads(line) for line in f]

    def sop_uids(self):
        """SOP Instance UIDs of every object the export wrote."""
        import pydicom
        uids = []
        for root, _, files in os.walk(self.out):
            for f in files:
                if f.endswith(".dcm"):
                    uids.append(pydicom.dcmread(os.path.join(root, f), stop_before_pixels=True).SOPInstanceUID)
        return sorted(uids)

    def clean(self):
        shutil.rmtree(self.dir, ignore_errors=True)


class StoreScp:
    def __init__(self, port, folder, *extra):
        os.makedirs(folder, exist_ok=True)
        self.folder = folder
        self.p = subprocess.Popen([need("storescp"), "-aet", "STORESCP", "-od", folder, "-uf", *extra, str(port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_port(port)

    def uids(self):
        import pydicom
        return sorted(pydicom.dcmread(os.path.join(self.folder, f), stop_before_pixels=True).SOPInstanceUID
                      for f in os.listdir(self.folder))

    def stop(self):
        self.p.terminate()
        self.p.wait(10)


class CutProxy:
    """Forwards 127.0.0.1:port to upstream; while `limit` is set, closes each connection
    once that many bytes went from the client to the server (inside an instance)."""

    def __init__(self, upstream, limit):
        self.upstream, self.limit = upstream, limit
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.sock.listen(8)
        self.cuts = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            u = socket.create_connection(("127.0.0.1", self.upstream))
            threading.Thread(target=self._pump, args=(c, u, self.limit), daemon=True).start()
            threading.Thread(target=self._pump, args=(u, c, None), daemon=True).start()

    def _pump(self, a, b, limit):
        sent = 0
        try:
            while True:
                data = a.recv(65536)
                if not data:
                    break
                if limit is not None and sent + len(data) >= limit:
                    b.sendall(data[:limit - sent])
                    self.cuts += 1
                    break
                b.sendall(data)
                sent += len(data)
        except OSError:
            pass
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()


def check(cond, msg, out=""):
    if not cond:
        print("FAIL: " + msg)
        if out:
            print(out)
        sys.exit(1)


def delivered_exactly_once(w, received_uids, out, expected=None):
    st = w.status()
    check(not st["pending"], "the outbox still holds %d series after the retry" % len(st["pending"]), out)
    check(len(st["delivered"]) == w.series, "%d series delivered, expected %d" % (len(st["delivered"]), w.series), out)
    expected = expected or w.sop_uids()
    check(len(expected) == w.instances, "the export holds %d objects, expected %d" % (len(expected), w.instances))
    check(received_uids == expected, "the node received %d objects (%d distinct) for %d written" %
          (len(received_uids), len(set(received_uids)), len(expected)), out)
    ev = [j["event"] for j in w.journal()]
    check(ev.count("delivered") == w.series, "journal: %d delivered events for %d series" %
          (ev.count("delivered"), w.series), "\n".join(ev))


def queued_and_reported(w, rc, out, what):
    check(rc == 1, "%s: export --send returned %d, expected 1 (not delivered)" % (what, rc), out)
    check("NOT delivered" in out and "ct4d send --retry" in out, "%s: the failure is not reported" % what, out)
    st = w.status()
    check(len(st["pending"]) == w.series, "%s: %d series pending, expected %d" % (what, len(st["pending"]), w.series), out)
    check(all(p["last_error"] for p in st["pending"]), "%s: a pending series without its error" % what)
    check(os.path.isdir(w.out) and len(w.sop_uids()) == w.instances, "%s: the export itself is incomplete" % what)
    ev = [j["event"] for j in w.journal()]
    check(ev.count("queued_for_retry") == w.series and "delivered" not in ev, "%s: journal %s" % (what, ev))
    print("  %s: %d series queued; first error: %s" % (what, w.series, st["pending"][0]["last_error"]))
    return st


def scenario_storescp():
    w = Work("scp")
    port = free_port()
    scp = StoreScp(port, os.path.join(w.dir, "scp"))
    try:
        rc, out = w.export("scp=STORESCP@127.0.0.1:%d" % port, "scp")
        check(rc == 0, "export --send to storescp returned %d" % rc, out)
        delivered_exactly_once(w, scp.uids(), out)
        j = w.journal()[-1]
        check(j["node"]["ae_title"] == "STORESCP" and j["node"]["port"] == port and j["time"].endswith("Z"),
              "journal line %s" % j)
        text = subprocess.run([CT4D, "send-status", w.outbox], stdout=subprocess.PIPE, text=True).stdout
        check("0 series pending, %d delivered" % w.series in text, "send-status: " + text)
        rc, out = w.retry("scp=STORESCP@127.0.0.1:%d" % port)
        check(rc == 0 and "holds nothing" in out and len(scp.uids()) == w.instances, "a second retry sent again", out)
        print("  storescp: %d objects of %d series arrived" % (w.instances, w.series))
    finally:
        scp.stop()
    w.clean()


def scenario_later():
    """A finished export sent afterwards: ct4d send EXPORT --to NODE."""
    w = Work("later")
    port = free_port()
    nodes = "scp=STORESCP@127.0.0.1:%d" % port
    rc, out = w.ct4d(nodes, "export", "--out", w.out, "--prior", w.prior, "--dvf", "3=" + w.dvf, *w.vols)
    check(rc == 0 and not os.path.exists(w.outbox), "export without --send", out)
    scp = StoreScp(port, os.path.join(w.dir, "scp"))
    try:
        rc, out = w.ct4d(nodes, "send", w.out, "--to", "scp", "--outbox", w.outbox)
        check(rc == 0, "ct4d send returned %d" % rc, out)
        delivered_exactly_once(w, scp.uids(), out)
    finally:
        scp.stop()
    print("  later: ct4d send delivered the finished export")
    w.clean()


def scenario_orthanc():
    w = Work("orthanc")
    o = Orthanc(os.path.join(w.dir, "orthanc"))
    try:
        rc, out = w.export("pacs=ORTHANC@127.0.0.1:%d" % o.dicom, "pacs")
        check(rc == 0, "export --send to Orthanc returned %d" % rc, out)
        counts = o.series_counts()
        with open(os.path.join(w.out, "export.json")) as f:
            ex = json.load(f)
        want = {s["series_instance_uid"]: s["images"] for s in ex["series"]}
        want.update({r["series_instance_uid"]: 1 for r in ex["registrations"]})
        check(counts == want, "Orthanc lists %s, expected %s" % (counts, want))
        print("  orthanc: /series lists %d series with %s instances" % (len(counts), sorted(counts.values())))
    finally:
        o.stop()
    w.clean()


def retry_until_delivered(w, nodes, received, expected=None):
    rc, out = w.retry(nodes)
    check(rc == 0, "the retry returned %d" % rc, out)
    delivered_exactly_once(w, received(), out, expected)


def scenario_down():
    w = Work("down")
    port = free_port()
    nodes = "tps=STORESCP@127.0.0.1:%d" % port
    rc, out = w.export(nodes, "tps")
    queued_and_reported(w, rc, out, "down")
    # The outbox holds the instances itself: the export folder may be gone by the retry.
    expected = w.sop_uids()
    shutil.rmtree(w.out)
    scp = StoreScp(port, os.path.join(w.dir, "scp"))
    try:
        retry_until_delivered(w, nodes, scp.uids, expected)
    finally:
        scp.stop()
    print("  down: delivered exactly once by the retry, the export folder removed before it")
    w.clean()


def scenario_refuse():
    w = Work("refuse")
    port = free_port()
    nodes = "tps=STORESCP@127.0.0.1:%d" % port
    scp = StoreScp(port, os.path.join(w.dir, "refused"), "--refuse")
    try:
        rc, out = w.export(nodes, "tps")
    finally:
        scp.stop()
    queued_and_reported(w, rc, out, "refuse")
    check(not os.listdir(os.path.join(w.dir, "refused")), "the refusing node stored something")
    scp = StoreScp(port, os.path.join(w.dir, "scp"))
    try:
        retry_until_delivered(w, nodes, scp.uids)
    finally:
        scp.stop()
    print("  refuse: delivered exactly once by the retry")
    w.clean()


def scenario_drop():
    w = Work("drop")
    w.retries = 0  # a retry within the run resumes past the cut: the first attempt alone is cut here
    port = free_port()
    scp = StoreScp(port, os.path.join(w.dir, "scp"))
    # Cut each association inside its third CT instance (the first two are acknowledged).
    size = NX * NY * 2 + 1500
    proxy = CutProxy(port, int(2.5 * size) + 600)
    nodes = "tps=STORESCP@127.0.0.1:%d" % proxy.port
    try:
        rc, out = w.export(nodes, "tps")
        st = queued_and_reported(w, rc, out, "drop")
        check(proxy.cuts > 0, "the proxy cut nothing")
        check(any(p["accepted"] > 0 for p in st["pending"]), "no instance was accepted before the cut", out)
        proxy.limit = None
        retry_until_delivered(w, nodes, scp.uids)
        resent = sum(j.get("sent", 0) for j in w.journal() if j["event"] == "delivered")
        check(resent < w.instances, "the retry sent %d instances again, the acknowledged ones included" % resent)
    finally:
        scp.stop()
    print("  drop: %d cuts; the retry sent only the %d unacknowledged instances, each arrived once" %
          (proxy.cuts, resent))
    w.clean()


def scenario_aet():
    """A node configured with the wrong AE title: Orthanc rejects the association; the
    corrected configuration applies to the retry."""
    w = Work("aet")
    o = Orthanc(os.path.join(w.dir, "orthanc"))
    try:
        rc, out = w.export("pacs=WRONG_AE@127.0.0.1:%d" % o.dicom, "pacs")
        queued_and_reported(w, rc, out, "aet")
        check(o.series_counts() == {}, "Orthanc stored something for a wrong AE title")
        rc, out = w.retry("pacs=ORTHANC@127.0.0.1:%d" % o.dicom)
        check(rc == 0 and "is now ORTHANC@" in out, "the retry with the corrected AE title returned %d" % rc, out)
        counts = o.series_counts()
        check(sorted(counts.values()) == [1, NZ, NZ, NZ], "Orthanc lists %s" % counts)
        st = w.status()
        check(not st["pending"] and all(d["ae_title"] == "ORTHANC" for d in st["delivered"]), "status %s" % st)
    finally:
        o.stop()
    print("  aet: rejected for a wrong AE title, delivered once to the corrected one")
    w.clean()


def scenario_tls():
    """DICOM over TLS to storescp +tls: delivered with the node's certificate trusted;
    queued and reported with another certificate trusted."""
    w = Work("tls")
    openssl = need("openssl")
    certs = {}
    for name in ("node", "other"):
        key, cert = os.path.join(w.dir, name + "_key.pem"), os.path.join(w.dir, name + "_cert.pem")
        subprocess.run([openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", cert,
                        "-subj", "/CN=" + name, "-days", "2"], check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        certs[name] = (key, cert)
    port = free_port()
    nodes = "tps=STORESCP@127.0.0.1:%d/tls" % port
    scp = StoreScp(port, os.path.join(w.dir, "scp"), "+tls", certs["node"][0], certs["node"][1], "-ic")
    try:
        rc, out = w.ct4d(nodes, "--set", "send.tls_ca_file=" + certs["other"][1], "export", "--out", w.out, "--prior",
                         w.prior, "--dvf", "3=" + w.dvf, "--send", "tps", "--outbox", w.outbox, *w.vols)
        queued_and_reported(w, rc, out, "tls, untrusted certificate")
        check(not scp.uids(), "storescp received instances over an untrusted TLS connection")
        rc, out = w.ct4d(nodes, "--set", "send.tls_ca_file=" + certs["node"][1], "send", "--retry", "--outbox", w.outbox)
        check(rc == 0, "the TLS retry returned %d" % rc, out)
        delivered_exactly_once(w, scp.uids(), out)
    finally:
        scp.stop()
    print("  tls: refused with an untrusted certificate, delivered once over TLS with the node's")
    w.clean()


def scenario_instance():
    w = Work("instance")
    flag = os.path.join(w.dir, "refuse-instance-2")
    open(flag, "w").close()
    lua = os.path.join(w.dir, "filter.lua")
    with open(lua, "w") as f:
        # An error in the filter fails the C-STORE (status 0xA700); returning false would
        # not: Orthanc 1.10 answers success to an instance its filter drops.
        f.write("function ReceivedInstanceFilter(dicom, origin, info)\n"
                "  local f = io.open('%s', 'r')\n"
                "  if f ~= nil then f:close() end\n"
                "  if f ~= nil and dicom.InstanceNumber == '2' then error('refused by the test') end\n"
                "  return true\n"
                "end\n" % flag)
    o = Orthanc(os.path.join(w.dir, "orthanc"), lua)
    nodes = "pacs=ORTHANC@127.0.0.1:%d" % o.dicom
    try:
        rc, out = w.export(nodes, "pacs")
        check(rc == 1, "a refused instance returned %d" % rc, out)
        st = w.status()
        check(len(st["pending"]) == 3 and all(p["accepted"] == NZ - 1 for p in st["pending"]),
              "the three CT series should wait with %d of %d accepted: %s" % (NZ - 1, NZ, st["pending"]), out)
        check("refused instance" in st["pending"][0]["last_error"], "error: " + st["pending"][0]["last_error"])
        print("  instance: 3 series queued; %s" % st["pending"][0]["last_error"])
        os.remove(flag)
        rc, out = w.retry(nodes)
        check(rc == 0, "the retry returned %d" % rc, out)
        counts = o.series_counts()
        check(sorted(counts.values()) == [1, NZ, NZ, NZ], "Orthanc lists %s" % counts)
        sent = [j.get("sent") for j in w.journal() if j["event"] == "delivered"][-3:]
        check(sent == [1, 1, 1], "the retry sent %s instances per series, expected only the refused one" % sent)
    finally:
        o.stop()
    print("  instance: the retry sent only the refused instances; Orthanc lists every series complete")
    w.clean()


SCENARIOS = {"storescp": scenario_storescp, "later": scenario_later, "orthanc": scenario_orthanc, "down": scenario_down,
             "refuse": scenario_refuse, "drop": scenario_drop, "aet": scenario_aet, "instance": scenario_instance,
             "tls": scenario_tls}

if __name__ == "__main__":
    try:
        import pydicom  # noqa: F401
    except ImportError as e:
        if os.environ.get("CI") == "true":
            print("FAIL: pydicom missing: %s" % e)
            sys.exit(1)
        print("skip: pydicom missing")
        sys.exit(SKIP)
    for name in sys.argv[2:] or list(SCENARIOS):
        t0 = time.time()
        SCENARIOS[name]()
        print("ok %s (%.1f s)" % (name, time.time() - t0))
