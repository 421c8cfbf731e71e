#!/usr/bin/env python3
"""How the dashboard's queue page scales with the number of jobs.

For each count N: a queue of N jobs (one real `physsplat submit`, its record copied N times with
other IDs and a mix of states), a dashboard on it, the time of `GET /api/queue` (three tries), and
in headless Chromium (through chromedriver) the time until the table holds every row and the
page's own render time of a poll (`data-render-ms` of the table). Prints one line per count.

    ci/dashboard_scale.py [--bin target/release/physsplat] [COUNTS...]   (default 1000 2000 5000 10000)

Needs /usr/bin/chromium and /usr/bin/chromedriver (ci/install-deps.sh --tests installs them).
"""

import argparse
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request

SPEC = """[job]
name = "scale"
[scene]
builtin = "ball"
count = 300
[camera]
width = 32
height = 24
[output]
frames = 24
fps = 24
"""

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--window-size=1280,900",
]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_queue(binary, root, n):
    """A queue of n jobs: one submitted for real, copied n - 1 times."""
    spec = os.path.join(root, "scale.toml")
    with open(spec, "w") as f:
        f.write(SPEC)
    queue = os.path.join(root, "queue")
    subprocess.run([binary, "submit", spec, "--queue", queue], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    jobs = os.path.join(queue, "jobs")
    (first,) = os.listdir(jobs)
    with open(os.path.join(jobs, first, "job.json")) as f:
        record = json.load(f)
    states = ["queued", "done", "failed", "cancelled"]
    for i in range(1, n):
        job_id = f"20200101-{i // 10000:06d}-{i % 10000:04d}"
        d = os.path.join(jobs, job_id)
        os.makedirs(os.path.join(d, "logs"))
        open(os.path.join(d, "lock"), "w").close()
        r = dict(record, id=job_id, state=states[i % 4], submitted_ms=record["submitted_ms"] - i * 1000)
        if r["state"] == "done":
            r["stage"] = None
        with open(os.path.join(d, "job.json"), "w") as f:
            json.dump(r, f)
    return queue


def webdriver(port, method, path, body=None):
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method=method, data=data,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=120) as r:
        return json.load(r)


def measure(binary, n):
    root = tempfile.mkdtemp(prefix="dashboard-scale-")
    server = driver = None
    try:
        queue = make_queue(binary, root, n)
        port = free_port()
        server = subprocess.Popen([binary, "dashboard", "--queue", queue, "--listen", f"127.0.0.1:{port}"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        server.stdout.readline()
        api = []
        size = 0
        for _ in range(3):
            t = time.time()
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/queue", timeout=120) as r:
                size = len(r.read())
            api.append(time.time() - t)
        dport = free_port()
        driver = subprocess.Popen(["/usr/bin/chromedriver", f"--port={dport}"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", dport), timeout=1).close()
                break
            except OSError:
                time.sleep(0.1)
        args = CHROMIUM_FLAGS + [f"--user-data-dir={os.path.join(root, 'profile')}"]
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": "/usr/bin/chromium", "args": args}}}}
        session = webdriver(dport, "POST", "/session", caps)["value"]["sessionId"]
        rows_js = {"script": "return document.querySelectorAll('#queue-table tbody tr').length", "args": []}
        t = time.time()
        webdriver(dport, "POST", f"/session/{session}/url", {"url": f"http://127.0.0.1:{port}/#/"})
        while webdriver(dport, "POST", f"/session/{session}/execute/sync", rows_js)["value"] < n:
            if time.time() - t > 120:
                raise RuntimeError(f"the table never held {n} rows")
            time.sleep(0.05)
        first_paint = time.time() - t
        renders = []
        render_js = {"script": "return document.getElementById('queue-table').dataset.renderMs", "args": []}
        for _ in range(3):
            time.sleep(2.5)
            renders.append(float(webdriver(dport, "POST", f"/session/{session}/execute/sync", render_js)["value"]))
        webdriver(dport, "DELETE", f"/session/{session}")
        print(f"{n:6d} jobs: /api/queue {min(api):.3f}-{max(api):.3f} s ({size / 1e6:.2f} MB), "
              f"table filled {first_paint:.2f} s after opening, a poll renders in "
              f"{min(renders):.0f}-{max(renders):.0f} ms", flush=True)
    finally:
        for p in (driver, server):
            if p:
                p.kill()
                p.wait()
        shutil.rmtree(root, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="target/release/physsplat")
    ap.add_argument("counts", nargs="*", type=int, default=[1000, 2000, 5000, 10000])
    a = ap.parse_args()
    for n in a.counts:
        measure(os.path.abspath(a.bin), n)


if __name__ == "__main__":
    main()
