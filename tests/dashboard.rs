//! The dashboard through the real binary: a server on 127.0.0.1 over a real queue, a real worker
//! running what the API submitted, and raw HTTP requests (so paths reach the server exactly as
//! written, `../` included).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_physsplat"));
    c.env("RUST_LOG", "physsplat=info").env_remove("PHYSSPLAT_QUEUE");
    c
}

/// The address in the line a dashboard prints on stdout once it listens.
fn printed_address(child: &mut Child) -> SocketAddr {
    let mut out = child.stdout.take().unwrap();
    let mut line = Vec::new();
    let mut byte = [0u8; 1];
    while out.read(&mut byte).unwrap_or(0) == 1 && byte[0] != b'\n' {
        line.push(byte[0]);
    }
    let line = String::from_utf8_lossy(&line).into_owned();
    line.strip_prefix("dashboard on http://")
        .and_then(|r| r.split('/').next())
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"))
}

/// A dashboard process, killed when dropped.
struct Server {
    child: Child,
    addr: SocketAddr,
    csrf: String,
    token: Option<String>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    fn start(queue: &Path, specs_root: &Path, extra: &[&str]) -> Server {
        let mut child = bin()
            .arg("dashboard")
            .arg("--queue")
            .arg(queue)
            .arg("--specs-root")
            .arg(specs_root)
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the dashboard starts");
        let addr = printed_address(&mut child);
        let mut server = Server { child, addr, csrf: String::new(), token: None };
        server.csrf = server.page_csrf();
        server
    }

    fn page_csrf(&self) -> String {
        let page = self.get("/");
        assert_eq!(page.status, 200, "{}", page.text());
        let html = page.text();
        let at = html.find("name=\"csrf\" content=\"").expect("the page carries its CSRF token");
        html[at + 21..].split('"').next().unwrap().to_string()
    }

    fn request(&self, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Reply {
        let mut all: Vec<(String, String)> = vec![
            ("Host".into(), format!("127.0.0.1:{}", self.addr.port())),
            ("Connection".into(), "close".into()),
        ];
        if let Some(t) = &self.token {
            all.push(("Authorization".into(), format!("Bearer {t}")));
        }
        all.extend(headers.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        raw_request(self.addr, method, path, &all, body)
    }

    fn get(&self, path: &str) -> Reply {
        self.request("GET", path, &[], b"")
    }

    fn post(&self, path: &str, body: &Value) -> Reply {
        let csrf = self.csrf.clone();
        let headers = [("Content-Type", "application/json"), ("X-Physsplat-Csrf", csrf.as_str())];
        self.request("POST", path, &headers, body.to_string().as_bytes())
    }

    fn json(&self, path: &str) -> Value {
        let r = self.get(path);
        assert_eq!(r.status, 200, "GET {path}: {}", r.text());
        r.json()
    }
}

struct Reply {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Reply {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("{e}: {}", self.text()))
    }
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }
}

/// One HTTP/1.1 request on a fresh connection; the path goes out byte for byte.
fn raw_request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(String, String)],
    body: &[u8],
) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\n");
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
    s.write_all(head.as_bytes()).unwrap();
    // A server may answer (413) before it read a long body, and close: not an error here.
    let _ = s.write_all(body);
    // Reads the head, then the body by its length (a WebDriver server keeps the connection
    // open whatever the request says), to the end otherwise.
    let mut bytes = Vec::new();
    let mut buf = [0u8; 65536];
    let split = loop {
        if let Some(i) = bytes.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        let n = s.read(&mut buf).unwrap_or(0);
        assert!(n > 0, "the connection closed before a response head");
        bytes.extend_from_slice(&buf[..n]);
    };
    let head = String::from_utf8_lossy(&bytes[..split]).into_owned();
    let mut lines = head.lines();
    let status = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let find = |name: &str| {
        headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.clone())
    };
    let mut body = bytes[split + 4..].to_vec();
    if let Some(len) = find("content-length").and_then(|l| l.parse::<usize>().ok()) {
        while body.len() < len {
            let n = s.read(&mut buf).unwrap_or(0);
            if n == 0 {
                break;
            }
            body.extend_from_slice(&buf[..n]);
        }
    } else {
        let _ = s.read_to_end(&mut body);
        if find("transfer-encoding").is_some_and(|v| v.contains("chunked")) {
            body = dechunk(&body);
        }
    }
    Reply { status, headers, body }
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(eol) = data.windows(2).position(|w| w == b"\r\n") else { return out };
        let size =
            usize::from_str_radix(String::from_utf8_lossy(&data[..eol]).trim(), 16).unwrap_or(0);
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[eol + 2..eol + 2 + size]);
        data = &data[eol + 4 + size..];
    }
}

/// A tiny simulated job with a video; `extra` goes into `[job]`.
fn spec_text(name: &str, extra: &str) -> String {
    format!(
        "[job]\nname = \"{name}\"\n{extra}\n[scene]\nbuiltin = \"ball\"\ncount = 300\n\
         [material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 16\n\
         [camera]\nwidth = 32\nheight = 24\n[output]\nframes = 3\nfps = 3\nvideo = true\nkeep_frames = true\n"
    )
}

fn job_row(server: &Server, id: &str) -> Value {
    let q = server.json("/api/queue");
    q["jobs"].as_array().unwrap().iter().find(|j| j["id"] == id).cloned().unwrap_or(Value::Null)
}

fn cli_submit(dir: &Path, queue: &Path, spec: &Path) -> String {
    let out =
        bin().arg("submit").arg(spec).arg("--queue").arg(queue).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn a_job_submitted_through_the_api_runs_with_a_worker_and_its_states_appear_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    let server = Server::start(&queue, dir.path(), &[]);
    // Relative to --specs-root, as the user wrote it.
    let text = spec_text("api-job", "output_dir = \"renders\"");
    let r = server.post("/api/submit", &json!({ "toml": text, "file_name": "api job.toml" }));
    assert_eq!(r.status, 200, "{}", r.text());
    let reply = r.json();
    let id = reply["ids"][0].as_str().unwrap().to_string();
    let saved = PathBuf::from(reply["spec"].as_str().unwrap());
    assert!(saved.starts_with(queue.join("dashboard/specs")), "{saved:?}");
    assert!(saved.to_string_lossy().ends_with("-api_job.toml"), "{saved:?}");
    let row = job_row(&server, &id);
    assert_eq!((row["state"].as_str(), row["stage"].as_str()), (Some("queued"), Some("simulate")));
    let job_dir = PathBuf::from(row["output"].as_str().unwrap());
    assert_eq!(job_dir, dir.path().join("renders/api-job"), "paths resolve against --specs-root");

    let mut worker = bin()
        .arg("worker")
        .arg("--queue")
        .arg(&queue)
        .args(["--once", "--poll", "0.1", "--renew", "0.1"])
        .args(["--on-done", "echo \"$PHYSSPLAT_JOB_ID is $PHYSSPLAT_JOB_STATE\""])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut seen: Vec<(String, String)> = Vec::new();
    let start = Instant::now();
    loop {
        let row = job_row(&server, &id);
        let state = (
            row["state"].as_str().unwrap_or("").to_string(),
            row["stage"].as_str().unwrap_or("-").to_string(),
        );
        if seen.last() != Some(&state) {
            seen.push(state.clone());
        }
        if state.0 == "done" || state.0 == "failed" {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "the job did not finish: {seen:?}");
        std::thread::sleep(Duration::from_millis(15));
    }
    assert!(worker.wait().unwrap().success());
    // Every state seen comes later in the job's life than the one before it.
    let order = [
        ("queued", "simulate"),
        ("running", "simulate"),
        ("queued", "render"),
        ("running", "render"),
        ("queued", "encode"),
        ("running", "encode"),
        ("done", "-"),
    ];
    let rank = |s: &(String, String)| {
        order.iter().position(|(a, b)| a == &s.0 && b == &s.1).unwrap_or_else(|| panic!("{s:?}"))
    };
    let ranks: Vec<usize> = seen.iter().map(rank).collect();
    assert!(ranks.windows(2).all(|w| w[0] < w[1]), "states out of order: {seen:?}");
    assert!(seen.iter().any(|s| s.0 == "running"), "no running state seen: {seen:?}");

    let view = server.json(&format!("/api/jobs/{id}"));
    let runs = view["runs"].as_array().unwrap();
    let stages: Vec<&str> = runs.iter().map(|r| r["stage"].as_str().unwrap()).collect();
    assert_eq!(stages, ["simulate", "render", "encode"]);
    assert!(runs.iter().all(|r| r["exit"] == "exit 0" && r["duration_s"].as_f64().is_some()));
    assert!(!runs[0]["log_tail"].as_array().unwrap().is_empty(), "log tails: {view}");
    assert!(view["resolved_spec"].as_str().unwrap().contains("api-job"));
    assert_eq!(view["files"]["thumbnail_frame"], 2);
    let png = server.get(view["files"]["thumbnail"].as_str().unwrap());
    assert_eq!((png.status, png.header("content-type")), (200, Some("image/png")));
    assert_eq!(png.body, std::fs::read(job_dir.join("frames/00002.png")).unwrap());
    let video = view["files"]["video"].as_str().unwrap();
    let part = server.request("GET", video, &[("Range", "bytes=0-99")], b"");
    assert_eq!(part.status, 206);
    let mp4 = std::fs::read(job_dir.join("video.mp4")).unwrap();
    assert_eq!(part.body, &mp4[..100]);
    assert_eq!(part.header("content-range"), Some(format!("bytes 0-99/{}", mp4.len()).as_str()));
    assert_eq!(server.get(video).body, mp4);

    let stats = server.json(&format!("/api/jobs/{id}/stats"));
    let frames = stats["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3, "{stats}");
    assert!(
        frames[1]["substeps"].as_u64().unwrap() > 0 && frames[2]["max_speed"].as_f64().is_some()
    );
    let rates = stats["rates"].as_array().unwrap();
    assert!(!rates.is_empty(), "the simulate stage's progress records give a rate: {stats}");
    assert!(rates.iter().all(|r| r["frames_per_s"].as_f64().unwrap() > 0.0));

    // The worker that ran it, stopped, and the command it ran when the job was done.
    let workers = server.json("/api/workers");
    let w = &workers["workers"][0];
    assert_eq!((w["state"].as_str(), w["dead"].as_bool()), (Some("stopped"), Some(false)));
    assert_eq!((w["sim_slots"].as_u64(), w["render_slots"].as_u64()), (Some(1), Some(1)));
    assert!(
        w["running"].as_array().unwrap().is_empty()
            && w["left_jobs"].as_array().unwrap().is_empty()
    );
    assert_eq!(runs[0]["worker"], w["id"]);
    let n = server.json("/api/notifications");
    let note = &n["notifications"][0];
    assert_eq!((note["job"].as_str(), note["state"].as_str()), (Some(id.as_str()), Some("done")));
    assert_eq!(note["exit"], "exit 0");
    assert_eq!(note["log_tail"], json!([format!("{id} is done")]));
}

#[test]
fn a_killed_worker_shows_as_dead_with_the_job_it_left() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    let spec = dir.path().join("long.toml");
    // Long enough to be running when its worker is killed.
    let text = spec_text("long", "")
        .replace("frames = 3\nfps = 3", "frames = 400\nfps = 24")
        .replace("count = 300", "count = 4000");
    std::fs::write(&spec, text).unwrap();
    let id = cli_submit(dir.path(), &queue, &spec);
    let server = Server::start(&queue, dir.path(), &[]);
    let mut worker = bin()
        .arg("worker")
        .arg("--queue")
        .arg(&queue)
        .args(["--poll", "0.1", "--renew", "0.1", "--lease-ttl", "0.6"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let worker_id = loop {
        let w = server.json("/api/workers");
        let running = &w["workers"][0]["running"];
        if running[0]["job"] == id.as_str() {
            assert_eq!(w["workers"][0]["dead"], false);
            assert!(running[0]["lease_age_s"].as_f64().is_some(), "{w}");
            break w["workers"][0]["id"].as_str().unwrap().to_string();
        }
        assert!(start.elapsed() < Duration::from_secs(30), "the worker did not take the job: {w}");
        std::thread::sleep(Duration::from_millis(50));
    };
    // The running stage's progress records give the queue row a rate and the time left.
    let start = Instant::now();
    loop {
        let row = job_row(&server, &id);
        if let Some(fps) = row["rate"]["frames_per_s"].as_f64() {
            assert!(fps > 0.0 && row["rate"]["eta_s"].as_f64().unwrap() > 0.0, "{row}");
            assert_eq!(
                (row["state"].as_str(), row["stage"].as_str()),
                (Some("running"), Some("simulate"))
            );
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "no rate while running: {row}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let lease: Value = serde_json::from_slice(
        &std::fs::read(queue.join(format!("jobs/{id}/lease.json"))).unwrap(),
    )
    .unwrap();
    worker.kill().unwrap();
    worker.wait().unwrap();
    let start = Instant::now();
    let w = loop {
        let w = server.json("/api/workers");
        if w["workers"][0]["dead"] == true {
            break w;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "never dead: {w}");
        std::thread::sleep(Duration::from_millis(50));
    };
    // Its stage runs on, orphaned, holding the job's lock.
    let row = &w["workers"][0];
    assert_eq!(row["id"], worker_id.as_str());
    assert_eq!(row["left_jobs"], json!([id]));
    assert_eq!(job_row(&server, &id)["state"], "running");
    let group = lease["child_pid"].as_i64().unwrap();
    let _ = Command::new("kill").args(["-KILL", "--", &format!("-{group}")]).status();
}

#[test]
fn cancel_retry_and_priority_act_through_the_scheduler() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    let spec = dir.path().join("a.toml");
    std::fs::write(&spec, spec_text("a", "")).unwrap();
    let id = cli_submit(dir.path(), &queue, &spec);
    let server = Server::start(&queue, dir.path(), &[]);
    let r = server.post(&format!("/api/jobs/{id}/priority"), &json!({ "priority": 5 }));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(job_row(&server, &id)["priority"], 5);
    let r = server.post(&format!("/api/jobs/{id}/priority"), &json!({ "priority": "high" }));
    assert_eq!(r.status, 422, "{}", r.text());
    let r = server.post(&format!("/api/jobs/{id}/retry"), &json!({}));
    assert_eq!(r.status, 409, "a queued job is not retried: {}", r.text());
    let r = server.post(&format!("/api/jobs/{id}/cancel"), &json!({}));
    assert_eq!((r.status, r.json()["outcome"].as_str()), (200, Some("cancelled")));
    assert_eq!(job_row(&server, &id)["state"], "cancelled");
    let r = server.post(&format!("/api/jobs/{id}/priority"), &json!({ "priority": 1 }));
    assert_eq!(r.status, 409, "{}", r.text());
    // A worker that already saw the job cancelled takes it again once it is retried.
    let mut worker = bin()
        .arg("worker")
        .arg("--queue")
        .arg(&queue)
        .args(["--poll", "0.1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let registered =
        || std::fs::read_dir(queue.join("workers")).map(|d| d.count() > 0).unwrap_or(false);
    let start = Instant::now();
    while !registered() || start.elapsed() < Duration::from_millis(500) {
        assert!(start.elapsed() < Duration::from_secs(30), "the worker did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    let r = server.post(&format!("/api/jobs/{id}/retry"), &json!({}));
    assert_eq!(r.status, 200, "{}", r.text());
    let row = job_row(&server, &id);
    assert_eq!(row["priority"].as_i64(), Some(5));
    assert_eq!(row["cancel_requested"], false);
    let start = Instant::now();
    while job_row(&server, &id)["state"] != "done" {
        assert!(start.elapsed() < Duration::from_secs(60), "the retried job did not run");
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = worker.kill();
    let _ = worker.wait();
    assert_eq!(job_row(&server, &id)["state"], "done");
    let r = server.post(&format!("/api/jobs/{id}/cancel"), &json!({}));
    assert_eq!(r.json()["outcome"], "already_finished");
    let r = server.post("/api/jobs/nope/cancel", &json!({}));
    assert_eq!(r.status, 404);
}

#[test]
fn a_spec_with_a_typo_is_refused_with_its_line_and_column_as_validate_prints_it() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    let server = Server::start(&queue, dir.path(), &[]);
    let text = spec_text("typo", "").replace("frames = 3", "fram = 3");
    let r = server.post("/api/submit", &json!({ "toml": text, "file_name": "typo.toml" }));
    assert_eq!(r.status, 422, "{}", r.text());
    let errors = r.json()["errors"].clone();
    let line = text.lines().position(|l| l.starts_with("fram ")).unwrap() + 1;
    assert_eq!(
        (errors[0]["line"].as_u64(), errors[0]["column"].as_u64()),
        (Some(line as u64), Some(1))
    );
    // The same text in a file: `validate` prints the same error.
    std::fs::write(dir.path().join("typo.toml"), &text).unwrap();
    let out = bin().arg("validate").arg("typo.toml").current_dir(dir.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let first_line = errors[0]["text"].as_str().unwrap().lines().next().unwrap().to_string();
    assert!(stderr.contains(&first_line), "{first_line:?} not in\n{stderr}");
    assert!(first_line.contains("did you mean"), "{first_line}");
    // A typo'd override fails like --set.
    let good = spec_text("typo", "");
    let r = server.post("/api/submit", &json!({ "toml": good, "set": ["output.fram=2"] }));
    assert_eq!(r.status, 422, "{}", r.text());
    let api = r.json()["errors"][0]["text"].as_str().unwrap().to_string();
    std::fs::write(dir.path().join("good.toml"), &good).unwrap();
    let out = bin()
        .args(["validate", "good.toml", "--set", "output.fram=2"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let cli = String::from_utf8_lossy(&out.stderr);
    assert!(cli.contains(api.lines().next().unwrap()), "{api:?} not in\n{cli}");
    // Nothing was queued or left behind.
    assert!(server.json("/api/queue")["jobs"].as_array().unwrap().is_empty());
    let saved = std::fs::read_dir(queue.join("dashboard/specs")).map(|d| d.count()).unwrap_or(0);
    assert_eq!(saved, 0);
    // The form's overrides and preview reach the job as `--set` and `--preview` do.
    let r = server.post(
        "/api/submit",
        &json!({ "toml": good, "set": ["output.frames=2"], "preview": true, "priority": 3 }),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let id = r.json()["ids"][0].as_str().unwrap().to_string();
    let record = server.json(&format!("/api/jobs/{id}"))["record"].clone();
    assert_eq!(record["overrides"], json!(["output.frames=2"]));
    assert_eq!((record["preview"].as_bool(), record["frames"].as_u64()), (Some(true), Some(2)));
    assert_eq!(
        (record["name"].as_str(), record["priority"].as_i64()),
        (Some("typo-preview"), Some(3))
    );
}

#[test]
fn paths_outside_a_job_folder_links_big_bodies_and_foreign_hosts_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    let spec = dir.path().join("a.toml");
    std::fs::write(&spec, spec_text("a", "")).unwrap();
    let id = cli_submit(dir.path(), &queue, &spec);
    let job_dir = dir.path().join("out/a");
    std::fs::create_dir_all(job_dir.join("frames")).unwrap();
    std::fs::write(job_dir.join("frames/00000.png"), b"png").unwrap();
    std::fs::write(dir.path().join("secret.txt"), b"TOP-SECRET-CONTENT").unwrap();
    std::os::unix::fs::symlink(dir.path().join("secret.txt"), job_dir.join("frames/00001.png"))
        .unwrap();
    std::os::unix::fs::symlink(dir.path(), job_dir.join("up")).unwrap();
    // A corrupt job record beside it.
    let bad = queue.join("jobs/20261201-000000-bad0");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("job.json"), b"{ not json").unwrap();

    let server = Server::start(&queue, dir.path(), &[]);
    let file = |rel: &str| server.get(&format!("/api/jobs/{id}/files/{rel}"));
    assert_eq!(file("frames/00000.png").status, 200);
    for rel in [
        "../../secret.txt",
        "frames/../../../secret.txt",
        "%2e%2e/%2e%2e/secret.txt",
        "..%2f..%2fsecret.txt",
        "frames/00001.png",
        "up/secret.txt",
        "%2fetc%2fpasswd",
    ] {
        let r = file(rel);
        assert!(matches!(r.status, 403 | 404 | 400), "{rel}: {} {}", r.status, r.text());
        assert!(!r.text().contains("TOP-SECRET"), "{rel} leaked the file");
    }
    assert_eq!(file("frames/00001.png").status, 403, "a link is refused, not followed");
    // A body over the limit.
    let big = vec![b'x'; 10 << 20];
    let csrf = server.csrf.clone();
    let r = server.request(
        "POST",
        "/api/submit",
        &[("Content-Type", "application/json"), ("X-Physsplat-Csrf", &csrf)],
        &big,
    );
    assert_eq!(r.status, 413, "{}", r.text());
    // Actions need the page's CSRF header, and a request from another site is refused.
    let r = server.request("POST", &format!("/api/jobs/{id}/cancel"), &[], b"{}");
    assert_eq!(r.status, 403);
    let r = server.request(
        "POST",
        &format!("/api/jobs/{id}/cancel"),
        &[("X-Physsplat-Csrf", &csrf), ("Origin", "http://evil.example")],
        b"{}",
    );
    assert_eq!(r.status, 403);
    // DNS rebinding: a loopback dashboard answers only to loopback names.
    let all = vec![("Host".to_string(), "evil.example".to_string())];
    assert_eq!(raw_request(server.addr, "GET", "/api/queue", &all, b"").status, 403);
    // The corrupt record is an error row, and the server goes on.
    let q = server.json("/api/queue");
    assert_eq!(q["jobs"].as_array().unwrap().len(), 1);
    assert_eq!(q["unreadable"][0]["id"], "20261201-000000-bad0");
    assert!(q["unreadable"][0]["error"].as_str().unwrap().contains("job.json"));
    let r = server.get("/api/jobs/20261201-000000-bad0");
    assert_eq!(r.status, 500, "{}", r.text());
    assert!(r.json()["error"].as_str().unwrap().contains("not a valid record"));
    assert_eq!(server.get("/api/queue").status, 200);
    assert_eq!(job_row(&server, &id)["state"], "queued", "nothing was cancelled");
}

#[test]
fn off_loopback_every_route_needs_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    // Without a token, no other address.
    let out = bin()
        .arg("dashboard")
        .arg("--queue")
        .arg(&queue)
        .args(["--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--token-file"));
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "0123456789abcdef-token\n").unwrap();
    let mut server = {
        // Started by hand: the helper fetches the page, which needs the token.
        let mut child = bin()
            .arg("dashboard")
            .arg("--queue")
            .arg(&queue)
            .args(["--listen", "0.0.0.0:0", "--token-file"])
            .arg(&token_file)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // It listens on every address; the test reaches it on loopback.
        let port = printed_address(&mut child).port();
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        Server { child, addr, csrf: String::new(), token: None }
    };
    let routes = [
        ("GET", "/"),
        ("GET", "/app.js"),
        ("GET", "/style.css"),
        ("GET", "/api"),
        ("GET", "/api/queue"),
        ("GET", "/api/jobs/x"),
        ("GET", "/api/jobs/x/stats"),
        ("GET", "/api/jobs/x/thumbnail"),
        ("GET", "/api/jobs/x/files/video.mp4"),
        ("GET", "/api/workers"),
        ("GET", "/api/notifications"),
        ("GET", "/nothing/here"),
        ("POST", "/api/jobs/x/cancel"),
        ("POST", "/api/jobs/x/retry"),
        ("POST", "/api/jobs/x/priority"),
        ("POST", "/api/submit"),
        ("GET", "/?token=wrong"),
    ];
    for (method, path) in routes {
        let r = server.request(method, path, &[], b"");
        assert_eq!(r.status, 401, "{method} {path}: {}", r.text());
    }
    let wrong =
        server.request("GET", "/api/queue", &[("Authorization", "Bearer wrong-token-0123")], b"");
    assert_eq!(wrong.status, 401);
    // The query token sets a cookie that works from then on.
    let r = server.get("/?token=0123456789abcdef-token");
    assert_eq!(r.status, 303);
    let cookie = r.header("set-cookie").unwrap().split(';').next().unwrap().to_string();
    assert!(r.header("set-cookie").unwrap().contains("HttpOnly"));
    let r = server.request("GET", "/api/queue", &[("Cookie", &cookie)], b"");
    assert_eq!(r.status, 200, "{}", r.text());
    server.token = Some("0123456789abcdef-token".into());
    assert_eq!(server.get("/api/queue").status, 200);
    assert_eq!(server.get("/").status, 200);
}

/// A headless Chromium driven through chromedriver's WebDriver endpoint (Debian's `chromium`
/// and `chromium-driver`; `ci/install-deps.sh --tests` installs them).
struct Browser {
    driver: Child,
    addr: SocketAddr,
    session: String,
    _profile: tempfile::TempDir,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.call("DELETE", &format!("/session/{}", self.session), None);
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

impl Browser {
    /// `None` when Chromium or chromedriver is missing (the caller decides whether to fail).
    fn start() -> Option<Browser> {
        let (chromium, driver) =
            (Path::new("/usr/bin/chromium"), Path::new("/usr/bin/chromedriver"));
        if !chromium.exists() || !driver.exists() {
            return None;
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let child = Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        let profile = tempfile::tempdir().unwrap();
        let mut browser =
            Browser { driver: child, addr, session: String::new(), _profile: profile };
        let start = Instant::now();
        while TcpStream::connect(addr).is_err() {
            assert!(start.elapsed() < Duration::from_secs(20), "chromedriver does not listen");
            std::thread::sleep(Duration::from_millis(50));
        }
        // The flags this machine's closed network needs, and a fresh profile.
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--window-size=1280,900",
            &format!("--user-data-dir={}", browser._profile.path().display()),
        ];
        let caps = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": { "binary": chromium, "args": args }
        }}});
        let reply = browser.call("POST", "/session", Some(&caps));
        browser.session = reply["value"]["sessionId"].as_str().expect("a session").to_string();
        Some(browser)
    }

    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Value {
        let headers = vec![
            ("Host".to_string(), self.addr.to_string()),
            ("Connection".to_string(), "close".to_string()),
            ("Content-Type".to_string(), "application/json".to_string()),
        ];
        let body = body.map(Value::to_string).unwrap_or_default();
        let r = raw_request(self.addr, method, path, &headers, body.as_bytes());
        serde_json::from_slice(&r.body).unwrap_or(Value::Null)
    }

    fn session_call(&self, method: &str, path: &str, body: Option<&Value>) -> Value {
        self.call(method, &format!("/session/{}{path}", self.session), body)
    }

    fn open(&self, url: &str) {
        self.session_call("POST", "/url", Some(&json!({ "url": url })));
    }

    /// The element `css` matches now, if any, or the driver's answer.
    fn find(&self, css: &str) -> Result<String, Value> {
        let r = self.session_call(
            "POST",
            "/element",
            Some(&json!({ "using": "css selector", "value": css })),
        );
        let id = r["value"]
            .as_object()
            .and_then(|map| map.iter().find(|(k, _)| k.starts_with("element-")))
            .and_then(|(_, v)| v.as_str().map(str::to_string));
        id.ok_or(r)
    }

    /// The element `css` matches, waiting for it to appear.
    fn element(&self, css: &str) -> String {
        let start = Instant::now();
        loop {
            match self.find(css) {
                Ok(id) => return id,
                Err(r) => {
                    assert!(start.elapsed() < Duration::from_secs(30), "no element `{css}`: {r}")
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn script(&self, script: &str) -> Value {
        self.session_call("POST", "/execute/sync", Some(&json!({ "script": script, "args": [] })))
            ["value"]
            .clone()
    }

    fn click(&self, element: &str) {
        self.session_call("POST", &format!("/element/{element}/click"), Some(&json!({})));
    }

    fn screenshot(&self, path: &Path) {
        let r = self.session_call("GET", "/screenshot", None);
        let png = base64_decode(r["value"].as_str().expect("a screenshot"));
        assert!(png.starts_with(b"\x89PNG"), "not a PNG");
        std::fs::write(path, png).unwrap();
    }
}

fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let clean: Vec<u8> =
        text.bytes().filter(|c| c.is_ascii_alphanumeric() || *c == b'+' || *c == b'/').collect();
    let mut out = Vec::with_capacity(clean.len() * 3 / 4);
    for chunk in clean.chunks(4) {
        let v: Vec<u32> = chunk.iter().map(|&c| u32::from(value(c))).collect();
        let n = v.iter().enumerate().fold(0u32, |acc, (i, x)| acc | (x << (18 - 6 * i)));
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..chunk.len().saturating_sub(1)]);
    }
    out
}

#[test]
fn in_a_browser_the_queue_lists_jobs_the_job_page_shows_its_frame_and_video_and_cancel_clicks() {
    let Some(browser) = Browser::start() else {
        let why = "/usr/bin/chromium or /usr/bin/chromedriver is missing; \
                   ci/install-deps.sh --tests installs them";
        assert!(std::env::var_os("PHYSSPLAT_REQUIRE_BROWSER").is_none(), "{why}");
        let _ = writeln!(std::io::stderr(), "skipping the browser test: {why}");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let queue = dir.path().join("queue");
    for name in ["done", "waiting"] {
        std::fs::write(dir.path().join(format!("{name}.toml")), spec_text(name, "")).unwrap();
    }
    let done = cli_submit(dir.path(), &queue, &dir.path().join("done.toml"));
    let out = bin()
        .arg("worker")
        .arg("--queue")
        .arg(&queue)
        .args(["--once", "--poll", "0.1"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let waiting = cli_submit(dir.path(), &queue, &dir.path().join("waiting.toml"));
    let server = Server::start(&queue, dir.path(), &[]);
    let base = format!("http://127.0.0.1:{}/", server.addr.port());
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    std::fs::create_dir_all(&shots).unwrap();

    browser.open(&format!("{base}#/"));
    browser.element(&format!("#queue-table tr[data-id=\"{done}\"][data-state=\"done\"]"));
    browser.element(&format!("#queue-table tr[data-id=\"{waiting}\"][data-state=\"queued\"]"));
    browser.screenshot(&shots.join("queue.png"));

    browser.open(&format!("{base}#/job/{done}"));
    browser.element("#job-video");
    browser.element("#job-thumbnail");
    let start = Instant::now();
    while browser.script("const i = document.getElementById('job-thumbnail'); return i && i.complete ? i.naturalWidth : 0;") != json!(32) {
        assert!(start.elapsed() < Duration::from_secs(30), "the thumbnail did not load");
        std::thread::sleep(Duration::from_millis(100));
    }
    let src = browser.script("return document.getElementById('job-video').getAttribute('src')");
    assert_eq!(src, json!(format!("/api/jobs/{done}/files/video.mp4")));
    browser.screenshot(&shots.join("job.png"));

    browser.open(&format!("{base}#/"));
    // The page redraws its rows every poll, so a button found just before a redraw is gone when
    // clicked: click the current one until the row says cancelled.
    let cancelled = format!("#queue-table tr[data-id=\"{waiting}\"][data-state=\"cancelled\"]");
    let start = Instant::now();
    while browser.find(&cancelled).is_err() {
        assert!(start.elapsed() < Duration::from_secs(30), "the cancel click never took");
        if let Ok(cancel) = browser.find(&format!("button.cancel[data-id=\"{waiting}\"]")) {
            browser.click(&cancel);
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    assert_eq!(job_row(&server, &waiting)["state"], "cancelled");
    assert_eq!(job_row(&server, &done)["state"], "done");
    let _ = writeln!(std::io::stderr(), "screenshots in {}", shots.display());
}
