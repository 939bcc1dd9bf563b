"""`ct4d run` and `ct4d rerun` end to end on the tiny phantom.

run_test.py CT4D SRC resume: a run with few restore iterations and 4 bins, killed (-9)
  during the restore of bin 2, run again: it resumes (the finished phases are not redone),
  the output holds each phase's series exactly once and whole, no temporary names are
  left; a repeated run redoes nothing; a changed restore setting redoes the restores and
  exports only; rerun refuses a setting it cannot honour.
run_test.py CT4D SRC full: the whole run of the 10 phases with the default settings, every
  phase's DICOM series and report.json, every restored phase better than both the prior
  and its FDK against the truth (scripts/report.py --check); then `rerun --phase K` with a
  changed setting changes phase K's outputs only and takes a fraction of the full run.
run_test.py CT4D SRC workers: the phases on two CPU workers (`--devices cpu,cpu`, each with
  half of --threads 2) give the same volumes, bit for bit, as one worker with 1 thread, the
  log lines naming each worker; then a phase that fails (its restore's output blocked by a
  folder): the phases in flight finish, the run exits non-zero naming the phase and the
  file, report.json marks it, and the next run resumes with that phase.
run_test.py CT4D SRC cluster: `run --prepare-only`, then the four phases as four `rerun`
  tasks at once on the shared work folder (a job array's tasks), then `run` for the report;
  and an acquisition without a planning CT (refused, then --phantom).
Skips (77) without numpy."""
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

try:
    import numpy as np  # noqa: F401  (report.py needs it)
except Exception as e:  # noqa: BLE001
    print("skip:", e)
    sys.exit(77)

CT4D, SRC, MODE = sys.argv[1], sys.argv[2], sys.argv[3]
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def ct4d(*args, expect=0):
    t = time.time()
    r = subprocess.run([CT4D, *args], capture_output=True, text=True)
    if r.returncode != expect:
        print(r.stdout[-3000:], r.stderr[-3000:])
        raise SystemExit(f"ct4d {' '.join(args)} exited {r.returncode}, expected {expect}")
    return r.stdout + r.stderr, time.time() - t


def stages_run(log):
    """The stages a run ran (not reused), from its log lines 'run: STAGE: ..., running'."""
    return {line.split("run: ")[1].split(":")[0] for line in log.splitlines() if "run: " in line and line.endswith(", running")}


def tree(root):
    """Relative path -> SHA-256 of every file under root."""
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def hidden(root):
    return [os.path.join(d, n) for d, dirs, files in os.walk(root) for n in dirs + files
            if n.startswith(".") and n != ".lock" and not n.startswith(".lock-") and n != ".ct4d-output"]


def check_series(out, bins, nz):
    """Each bin's series once, whole: dicom/phase_NN with nz DICOM files, nothing else."""
    dicom = os.path.join(out, "dicom")
    names = sorted(os.listdir(dicom))
    check(names == [f"phase_{k:02d}" for k in range(bins)], f"dicom/ holds one series per bin, once: {names}")
    for k in range(bins):
        d = os.path.join(dicom, f"phase_{k:02d}")
        files = sorted(os.listdir(d)) if os.path.isdir(d) else []
        whole = len(files) == nz and all(open(os.path.join(d, f), "rb").read()[128:132] == b"DICM" for f in files)
        check(whole, f"phase {k}: {len(files)} DICOM images of {nz}")
    check(not hidden(out), f"no temporary names left: {hidden(out)[:5]}")


with tempfile.TemporaryDirectory() as tmp:
    acq, out = os.path.join(tmp, "acq"), os.path.join(tmp, "out")
    ct4d("phantom", "--preset", "tiny", "--out", acq)
    nz = 48  # the tiny truth's grid, which run reconstructs on

    if MODE == "resume":
        quick = ["--set", "restore.max_iterations=3", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=4"]
        p = subprocess.Popen([CT4D, *quick, "run", acq, "--out", out], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
        first = []
        for line in p.stdout:
            first.append(line)
            if "run: restore_02:" in line and "running" in line:
                time.sleep(0.5)  # into the restore's work
                p.send_signal(signal.SIGKILL)
                break
        p.wait()
        check(p.returncode == -signal.SIGKILL, "the first run was killed during the restore of bin 2")
        # The stages that finished before the kill have their records. The host part of a
        # phase (export, delivery) runs beside the next phase's restore, so bin 1's export
        # may have been in flight.
        finished = {f[:-5] for f in os.listdir(os.path.join(out, "work", "records")) if f.endswith(".json")}
        check({"restore_00", "deliver_00", "restore_01"} <= finished and "restore_02" not in finished,
              f"bins 0 and 1 restored, bin 0 delivered before the kill: {sorted(finished)}")

        # What a writer killed mid-write leaves (core/file_io.hpp temp_sibling names): the
        # kill above may land between writes, so one is put there as a crash would.
        open(os.path.join(out, "work", "recon", ".restored_02.mha.part-999999-0.mha"), "wb").write(b"half")
        log, _ = ct4d(*quick, "run", acq, "--out", out)
        ran = stages_run(log)
        every = {"ingest", "sort", "fdk_prior"} | {f"{s}_{k:02d}" for s in ("fdk", "restore", "export", "deliver") for k in range(4)}
        check(not ran & finished, f"the resumed run did not redo finished stages: {sorted(ran & finished)}")
        check(ran == every - finished, f"the resumed run did every stage left: {sorted(ran)}")
        check({"restore_02", "deliver_02", "restore_03", "deliver_03"} <= ran, "the resumed run finished bins 2 and 3")
        check_series(out, 4, nz)
        rj = json.load(open(os.path.join(out, "report.json")))
        check(len(rj["phases"]) == 4 and all(ph["images"] == nz for ph in rj["phases"]), "report.json lists every phase's series")
        check(rj["phases"][0]["restore"]["redone"] is False and rj["phases"][3]["restore"]["redone"] is True,
              "report.json says what this run redid")
        check(all(ph["restore_summary"]["iterations"] > 0 for ph in rj["phases"]), "report.json holds each restore's summary")
        check(rj["quality"]["kind"] == "data residuals" and len(rj["quality"]["phases"]) == 4,
              "quality: the data residuals (4 bins: the 10-phase truth is not compared)")
        for k in range(4):
            q = rj["quality"]["phases"][k]
            check(q["final"] < q["initial"], f"phase {k}: data residual lowered {q['initial']:.4g} -> {q['final']:.4g}")

        before = tree(out)
        log, secs = ct4d(*quick, "run", acq, "--out", out)
        check(not stages_run(log), f"a repeated run redoes nothing ({secs:.1f} s): {sorted(stages_run(log))}")
        after = tree(out)
        check(before == after, "a repeated run leaves every output as it was, the report included")
        check("report made from these stage records stands" in log and "report script took" not in log,
              "a repeated run keeps the report (no report script)")

        log, _ = ct4d("--set", "restore.max_iterations=2", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=4", "run", acq, "--out", out)
        ran = stages_run(log)
        want = {f"{s}_{k:02d}" for s in ("restore", "export", "deliver") for k in range(4)}
        check(ran == want, f"a changed restore setting redoes the restores and exports only: {sorted(ran ^ want)}")
        check("stands" not in log and tree(out)["report.json"] != after["report.json"], "and makes the report again")
        check_series(out, 4, nz)

        # C-STORE from the run (run.send_to) to DCMTK's storescp on loopback: every phase's
        # series and registration arrive, the run redoes no stage for it, report.json says sent.
        scp = shutil.which("storescp")
        if scp:
            with socket.socket() as sk:
                sk.bind(("127.0.0.1", 0))
                port = sk.getsockname()[1]
            got = os.path.join(out, "..", "scp_received")
            os.makedirs(got, exist_ok=True)
            srv = subprocess.Popen([scp, "-aet", "STORESCP", "-od", got, "-uf", str(port)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                for _ in range(100):
                    with socket.socket() as sk:
                        if sk.connect_ex(("127.0.0.1", port)) == 0:
                            break
                    time.sleep(0.1)
                log, _ = ct4d("--set", "restore.max_iterations=2", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=4",
                              "--set", f"send.nodes=scp=STORESCP@127.0.0.1:{port}", "--set", "run.send_to=scp",
                              "run", acq, "--out", out)
                check(not stages_run(log), f"sending redoes no stage: {sorted(stages_run(log))}")
                n = len(os.listdir(got))
                check(n == 4 * nz + 4, f"storescp received every phase's {nz} images and its registration: {n} of {4 * nz + 4}")
                rj = json.load(open(os.path.join(out, "report.json")))
                check(all(ph.get("sent") is True for ph in rj["phases"]), "report.json: every phase sent")
            finally:
                srv.terminate()
                srv.wait(10)
        elif os.environ.get("CI") == "true":
            check(False, "storescp is missing and CI is true (scripts/setup.sh installs dcmtk)")

        work = os.path.join(out, "work")
        _, _ = ct4d("rerun", work, "--phase", "1", "--set", "fdk.cutoff=0.5", expect=2)
        check(True, "rerun refuses a setting of a stage it reuses (exit 2)")
        _, _ = ct4d("rerun", work, "--phase", "7", expect=2)
        check(True, "rerun refuses a bin the sorting does not have (exit 2)")

    elif MODE == "workers":
        quick = ["--set", "restore.max_iterations=1", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=4"]
        one, two = os.path.join(tmp, "one"), os.path.join(tmp, "two")
        log, _ = ct4d("run", acq, "--out", one, "--devices", "cpu,gpu", expect=2)
        check("--devices" in log and "'gpu'" in log, "--devices cpu,gpu refused (exit 2), naming the item")
        log, _ = ct4d("run", acq, "--out", one, "--devices", "cpu,cuda:99", expect=4)
        check("cuda:99" in log, "--devices cuda:99: no such device (exit 4)")
        ct4d(*quick, "--threads", "1", "run", acq, "--out", one, "--devices", "cpu")
        log, _ = ct4d(*quick, "--threads", "2", "run", acq, "--out", two, "--devices", "cpu,cpu")
        check("run: 4 phases on 2 workers (1 CPU threads each)" in log, "two workers of one thread each")
        vols = sorted(f for f in os.listdir(os.path.join(one, "work", "recon")) if f.endswith(".mha"))
        check(len(vols) == 13, f"13 volumes (prior, 4 FDK, 4 restored, 4 fields): {vols}")
        differ = [f for f in vols if tree(os.path.join(one, "work", "recon")).get(f) != tree(os.path.join(two, "work", "recon")).get(f)]
        check(not differ, f"two workers give the volumes of one, bit for bit: differ {differ}")
        check_series(two, 4, nz)
        rj = json.load(open(os.path.join(two, "report.json")))
        check(rj["workers"] == ["w1 cpu", "w2 cpu"], f"report.json: the workers {rj['workers']}")
        check({ph["worker"] for ph in rj["phases"]} == {"w1 cpu", "w2 cpu"}, "report.json: both workers ran phases")
        for w in ("w1", "w2"):
            check(any(l.startswith(f"[{w} cpu] restore: phase bin") for l in (x.split(" ", 2)[-1] for x in log.splitlines())),
                  f"log lines name worker {w} and its device")
        lines = log.splitlines()
        first_done = min(i for i, l in enumerate(lines) if "restore: phase bin" in l)
        started = {w for l in lines[:first_done] if "run: phase " in l for w in ("w1", "w2") if f"[{w} cpu]" in l}
        check(started == {"w1", "w2"}, f"two phases in flight at once (both workers started before a restore was done): {started}")

        # Phase 2 fails (its restored volume's name is taken by a folder).
        three = os.path.join(tmp, "three")
        block = os.path.join(three, "work", "recon", "restored_02.mha")
        os.makedirs(block)
        open(os.path.join(block, "keep"), "w").close()
        log, _ = ct4d(*quick, "--threads", "2", "run", acq, "--out", three, "--devices", "cpu,cpu", expect=2)
        check("run: phase 2 failed: " in log and "restored_02.mha" in log and "is a folder" in log,
              "the log names the failed phase, the file and the fault")
        last = [l for l in log.splitlines() if l.strip()][-1]
        check("restored_02.mha" in last and "configuration error" in last, f"the run's last line is the phase's error: {last}")
        records = os.listdir(os.path.join(three, "work", "records"))
        check(all(f"deliver_{k:02d}.json" in records for k in (0, 1)), "the phases in flight (0, 1) finished")
        check("restore_02.json" not in records, "no record of the failed restore")
        rj = json.load(open(os.path.join(three, "report.json")))
        check(not rj["complete"] and "restored_02.mha" in rj["phases"][2].get("failed", ""), "report.json marks phase 2 failed")
        check(rj["phases"][0]["complete"] and rj["phases"][1]["complete"], "report.json: phases 0 and 1 complete")
        started3 = "fdk_03.json" in records
        shutil.rmtree(block)
        log, _ = ct4d(*quick, "--threads", "2", "run", acq, "--out", three, "--devices", "cpu,cpu")
        ran = stages_run(log)
        check(not ran & {f"{s}_{k:02d}" for s in ("fdk", "restore", "export", "deliver") for k in (0, 1)},
              f"the next run reuses phases 0 and 1: ran {sorted(ran)}")
        check({"restore_02", "deliver_02"} <= ran and ("restore_03" in ran) != ("restore_03.json" in records),
              f"the next run does phase 2 (and 3 unless it had finished{', it had started' if started3 else ''})")
        check_series(three, 4, nz)

    elif MODE == "cluster":
        # What a Slurm job array or a Kubernetes Indexed Job runs (docs/cluster.md): the
        # preparation, then one task per phase on the shared work folder, all at once.
        quick = ["--set", "restore.max_iterations=2", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=4"]
        log, _ = ct4d(*quick, "run", acq, "--out", out, "--prepare-only")
        work = os.path.join(out, "work")
        check(stages_run(log) == {"ingest", "sort", "fdk_prior"}, f"--prepare-only: ingest, sort, prior: {sorted(stages_run(log))}")
        check(not os.listdir(os.path.join(out, "dicom")), "--prepare-only: no phase yet")
        tasks = [subprocess.Popen([CT4D, "rerun", work, "--phase", str(k)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True) for k in range(4)]
        logs = [t.communicate()[0] for t in tasks]
        check(all(t.returncode == 0 for t in tasks), f"four phase tasks at once: exits {[t.returncode for t in tasks]}")
        for k, l in enumerate(logs):
            check(stages_run(l) == {f"{s}_{k:02d}" for s in ("fdk", "restore", "export", "deliver")},
                  f"task {k}: its phase's stages only: {sorted(stages_run(l))}")
        check_series(out, 4, nz)
        log, _ = ct4d(*quick, "run", acq, "--out", out)
        check(not stages_run(log), f"the closing run redoes nothing: {sorted(stages_run(log))}")
        rj = json.load(open(os.path.join(out, "report.json")))
        check(rj["complete"] and all(ph["complete"] for ph in rj["phases"]), "report.json: every phase complete")

        # Four tasks at once again, now from the planning CT: the stage they share (its
        # alignment) runs in one of them, the others wait for it and reuse it; the last to
        # finish reports every phase as its record now stands.
        tasks = [subprocess.Popen([CT4D, "rerun", work, "--phase", str(k), "--set", "restore.prior=planning-ct"],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for k in range(4)]
        logs = [t.communicate()[0] for t in tasks]
        check(all(t.returncode == 0 for t in tasks), f"four planning-CT tasks at once: exits {[t.returncode for t in tasks]}")
        aligned = [k for k, l in enumerate(logs) if "align_prior" in stages_run(l)]
        check(len(aligned) == 1, f"the planning CT aligned once, not in every task: in tasks {aligned}")
        for k, l in enumerate(logs):
            check({f"restore_{k:02d}", f"export_{k:02d}"} <= stages_run(l), f"task {k} restored and exported its phase")
        rj = json.load(open(os.path.join(out, "report.json")))
        recs = [json.load(open(os.path.join(work, "records", f"restore_{k:02d}.json"))) for k in range(4)]
        check(rj["complete"] and rj["prior"]["setting"] == "planning-ct", "report.json: complete, from the planning CT")
        check(all(abs(rj["phases"][k]["restore"]["seconds"] - recs[k]["seconds"]) < 1e-9 for k in range(4)),
              "report.json holds every phase's new restore record, not those the last task read when it began: "
              f"{[rj['phases'][k]['restore']['seconds'] for k in range(4)]} against {[r['seconds'] for r in recs]}")

        # No planning CT: refused without --phantom (before any phase), else one study and
        # frame of reference for every phase of the run.
        noct, out2 = os.path.join(tmp, "noct"), os.path.join(tmp, "out2")
        ct4d("phantom", "--preset", "tiny", "--set", "planning_ct=false", "--out", noct)
        fast = ["--set", "restore.max_iterations=1", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=2"]
        log, _ = ct4d(*fast, "run", noct, "--out", out2, expect=3)
        check("--phantom" in log and not os.listdir(os.path.join(out2, "dicom")), "no planning CT: refused, naming --phantom")
        ct4d(*fast, "run", noct, "--out", out2, "--phantom")
        ids = [json.load(open(os.path.join(out2, "work", "export", f"phase_{k:02d}", "export.json"))) for k in range(2)]
        check(len({(i["study_instance_uid"], i["frame_of_reference_uid"]) for i in ids}) == 1 and ids[0]["patient_id"] == "CT4D-PHANTOM",
              "--phantom: every phase in one study and frame of reference")

    elif MODE == "mc":
        # restore.prior mc-fdk: every phase restored from the full-scan FDK, the
        # motion-compensated prior from their fields, every phase again from it; a phase
        # keeps the better fit. Refused with --prepare-only; a rerun of one phase uses it.
        mc = ["--set", "restore.prior=mc-fdk", "--set", "sorting.bins=3", "--set", "restore.max_iterations=6", "--set", "restore.refine_iterations=2"]
        log, _ = ct4d(*mc, "run", acq, "--out", out, "--prepare-only", expect=2)
        check("mc-fdk" in log and "--prepare-only" in log, "mc-fdk with --prepare-only: refused, naming both")
        log, _ = ct4d(*mc, "run", acq, "--out", out)
        ran = stages_run(log)
        check({"restore_first_00", "restore_first_02", "fdk_mc", "restore_00", "export_02"} <= ran,
              f"first restores, the motion-compensated prior, second restores and export ran: {sorted(ran)}")
        rec = os.path.join(out, "work", "recon")
        check(os.path.exists(os.path.join(rec, "prior_mc.mha")), "work/recon/prior_mc.mha written")
        for k in range(3):
            js = json.load(open(os.path.join(rec, f"restored_{k:02d}.json")))
            ref = js.get("refinement", {})
            print(f"     phase {k}: data first {ref.get('first_final_data')}, second {ref.get('second_final_data')}, kept {ref.get('kept')}")
            check(ref.get("kept", "").startswith(("first", "second")) and
                  js["data"]["final"] == min(ref["first_final_data"], ref["second_final_data"]),
                  f"phase {k}: the better of the two restores kept and recorded")
            check(("mc" in os.path.basename(js["prior"])) == ref["kept"].startswith("second"),
                  f"phase {k}: the summary names the prior of the restore kept ({os.path.basename(js['prior'])})")
        check_series(out, 3, nz)
        log, _ = ct4d(*mc, "run", acq, "--out", out)
        check(not stages_run(log), f"the run again redoes nothing: {sorted(stages_run(log))}")
        log, _ = ct4d("rerun", os.path.join(out, "work"), "--phase", "1", "--set", "restore.lambda=0.5")
        check(stages_run(log) == {"restore_first_01", "restore_01", "export_01", "deliver_01"},
              f"rerun of phase 1 with another lambda: its two restores, export and delivery only: {sorted(stages_run(log))}")
        ref = json.load(open(os.path.join(rec, "restored_01.json")))["refinement"]
        check(json.load(open(os.path.join(rec, "first", "restored_01.json")))["data"]["final"] == ref["first_final_data"],
              "the rerun kept or not the second restore against a first made with the same settings")

    elif MODE == "full":
        log, full_s = ct4d("run", acq, "--out", out)
        check(log.count("iteration") >= 10, "progress lines of the restore")
        check_series(out, 10, nz)
        rj = json.load(open(os.path.join(out, "report.json")))
        for k in ("ingest", "sort", "fdk_prior"):
            check(rj["stages"][k]["seconds"] > 0, f"report.json: {k} time {rj['stages'][k]['seconds']:.2f} s")
        check(all(ph["restore"]["seconds"] > 0 and ph["fdk"]["seconds"] > 0 for ph in rj["phases"]),
              "report.json: each phase's FDK and restore time")
        q = rj["quality"]
        check(q["kind"].startswith("against the phantom's truth") and len(q["phases"]) == 10, "report.json: quality against the truth")
        check(q["restored_beats_prior_and_fdk"]["passed"], f"every restored phase beats its prior and its FDK: "
              f"failed {q['restored_beats_prior_and_fdk']['failed_phases']}")
        check(all("ceiling" in e for e in q["phases"]) and q["restored_at_ceiling"]["passed"],
              f"every restored phase within 0.003 NCC of its ceiling (the FDK of all views frozen at its state): "
              f"failed {q.get('restored_at_ceiling', {}).get('failed_phases')}")
        # The tumour's volume: the truth's as measured (a 20 x 18 x 22 mm ellipsoid, 4147 mm^3,
        # on the truth's 4 mm voxels), and the restore recovers it from the motion-blurred
        # prior (whose tumour, smeared along its path, loses a fifth above the half-way level).
        vt = [e["tumour_volume_mm3"] for e in q["phases"]]
        check(all(0.8 * 4147 < v < 1.2 * 4147 for v in vt), f"the truth's tumour volumes {min(vt):.0f}..{max(vt):.0f} mm^3 "
              "within 20% of the ellipsoid's 4147")
        err = {w: sum(abs(e[w]["tumour_volume_pct"]) for e in q["phases"]) / len(q["phases"]) for w in ("prior", "restored")}
        check(err["restored"] < 0.5 * err["prior"] and "restored_tumour_within_targets" in q,
              f"the restored tumour's volume is off by {err['restored']:.1f}% on average, the prior's by {err['prior']:.1f}%")
        # The ceiling's tumour (every view, the breathing frozen): the data's own reach, within
        # 0.5 mm and 10% of the truth on every phase (measured 0.05-0.29 mm, -6.2..-2.0%; the
        # phase FDKs' tumours are off by up to 41%, the prior's by a fifth).
        cc = [(e["ceiling"]["tumour_com_mm"], e["ceiling"]["tumour_volume_pct"]) for e in q["phases"]]
        check(all(c <= 0.5 and abs(v) <= 10 for c, v in cc), "the ceiling's tumour within 0.5 mm and 10%: centre "
              f"{max(c for c, _ in cc):.2f} mm at most, volume {min(v for _, v in cc):+.1f}..{max(v for _, v in cc):+.1f}%")
        for e in q["phases"]:
            print(f"     phase {e['bin']}: NCC FDK {e['fdk']['ncc']:.3f} prior {e['prior']['ncc']:.3f} restored "
                  f"{e['restored']['ncc']:.3f} ceiling {e['ceiling']['ncc']:.3f}; RMSE HU {e['fdk']['rmse_hu']:.0f} "
                  f"{e['prior']['rmse_hu']:.0f} {e['restored']['rmse_hu']:.0f} {e['ceiling']['rmse_hu']:.0f}; tumour volume "
                  f"{e['restored']['tumour_volume_pct']:+.1f}% (prior {e['prior']['tumour_volume_pct']:+.1f}%)")
        r = subprocess.run([sys.executable, os.path.join(SRC, "scripts", "report.py"), "--run", out, "--check"],
                           capture_output=True, text=True)
        print(r.stdout.strip(), r.stderr.strip())
        check(r.returncode == 0, "report.py --check passes")
        html = open(os.path.join(out, "report.html")).read()
        check(html.count("data:image/png;base64,") >= 6, "report.html is self-contained with its pictures (trace, slices, field, convergence, time against error)")

        K = 4
        before = tree(out)
        log, rerun_s = ct4d("rerun", os.path.join(out, "work"), "--phase", str(K), "--set", "restore.lambda=0.02")
        after = tree(out)
        changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
        mine = (f"dicom/phase_{K:02d}/", f"registration/phase_{K:02d}/", f"work/recon/restored_{K:02d}.", f"work/recon/dvf_{K:02d}.",
                f"work/export/phase_{K:02d}/", f"work/records/restore_{K:02d}.", f"work/records/export_{K:02d}.",
                f"work/records/deliver_{K:02d}.", "work/hashes.json", f"work/.lock-phase_{K:02d}", "work/.lock-prior",
                "work/.lock-report", "report.", "report_", "REPORT.md")
        others = sorted(p for p in changed if not p.startswith(mine))
        check(not others, f"rerun --phase {K} changed phase {K}'s outputs only: others changed {others[:5]}")
        check(any(p.startswith(f"dicom/phase_{K:02d}/") for p in changed), f"rerun --phase {K} replaced its series")
        check(rerun_s < 0.35 * full_s, f"rerun took {rerun_s:.1f} s, the full run {full_s:.1f} s")
        check_series(out, 10, nz)
        rj = json.load(open(os.path.join(out, "report.json")))
        check(rj["phases"][K]["restore"]["redone"] and rj["phases"][K]["restore_summary"]["settings"]["lambda"] == 0.02,
              "report.json holds the rerun phase's new summary")
    else:
        raise SystemExit(f"unknown mode {MODE}")

print(f"{len(failures)} failed" if failures else "all checks passed")
sys.exit(1 if failures else 0)
