//! `lmbope view`: a recording served to a browser over HTTP from this machine (issue 11): the
//! viewer's page, the recording's bytes, a port in use, a recording still being written, and
//! a real headless browser drawing the blueprint (skipped where Chromium is missing).

use std::io::{Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use crate::util::{lmbope_err, lmbope_ok, repo};

/// A GET over plain TCP: (status code, body).
fn get(url: &str) -> (u16, Vec<u8>) {
    let (code, _, body) = get_from(url, None);
    (code, body)
}

/// A GET sent as a page of `origin` sends it (`Origin` header): (status code, headers, body).
fn get_from(url: &str, origin: Option<&str>) -> (u16, String, Vec<u8>) {
    let rest = url.strip_prefix("http://").expect("http url");
    let (host, path) = rest
        .split_once('/')
        .map_or((rest, "/".to_string()), |(h, p)| (h, format!("/{p}")));
    let mut s = std::net::TcpStream::connect(host).expect("connect");
    let origin = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
    write!(s, "GET {path} HTTP/1.0\r\nHost: {host}\r\n{origin}\r\n").expect("request");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).expect("response");
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("headers")
        + 4;
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .expect("status");
    (code, head, buf[split..].to_vec())
}

/// Two consecutive free ports (the viewer's and the recordings'), away from `avoid` (ports
/// of an earlier server may linger in TIME_WAIT).
fn free_ports(avoid: &[u16]) -> u16 {
    for _ in 0..50 {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let p = l.local_addr().expect("addr").port();
        drop(l);
        let near = avoid.iter().any(|&a| p.abs_diff(a) <= 2);
        if !near && p < u16::MAX && std::net::TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
    panic!("no two free ports");
}

/// A `view` process, killed when dropped (also when an assertion fails).
struct Served(Child);

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `view PATH` serving for a second: its exit status and what it said.
fn view_for_a_second(path: &Path, port: u16) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args([
            "view",
            path.to_str().expect("utf-8"),
            "--port",
            &port.to_string(),
            "--serve-secs",
            "1",
        ])
        .output()
        .expect("runs")
}

/// Starts `view` and returns the process and the URL it printed.
fn serve(path: &Path, port: u16) -> (Served, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args([
            "view",
            path.to_str().expect("utf-8"),
            "--port",
            &port.to_string(),
            "--serve-secs",
            "150",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let mut out = child.stdout.take().expect("stdout");
    let mut line = Vec::new();
    let mut byte = [0u8];
    while out.read(&mut byte).expect("read") == 1 && byte[0] != b'\n' {
        line.push(byte[0]);
    }
    (Served(child), String::from_utf8(line).expect("utf-8"))
}

#[test]
fn view_serves_the_web_viewer_and_the_recordings() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let data = repo().join("experiments/demo_data");
    let file = d.join("e.toml");
    std::fs::write(
        &file,
        format!(
            r#"
name = "viewed"
seeds = [0]
algos = ["l-mbop"]
[[datasets]]
name = "hmr"
paths = ["{}/hopper-medium-replay-15k.hdf5"]
size = 2000
[defaults]
latent = {{ hidden = [16], max_epochs = 2 }}
bc = {{ hidden = [16], max_epochs = 2 }}
fqe = {{ hidden = [16], max_steps = 30, warm_start_steps = 10, log_every = 10 }}
planner = {{ rollouts = 8, horizon = 3 }}
[eval]
episodes = 2
max_steps = 20
"#,
            data.display()
        ),
    )
    .expect("write");
    let out = d.join("out");
    lmbope_ok(&[
        "experiment",
        "run",
        file.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    lmbope_ok(&["experiment", "report", out.to_str().expect("utf-8")]);
    let port = free_ports(&[]);
    let (served, url) = serve(&out, port);
    assert!(
        url.starts_with(&format!("http://127.0.0.1:{port}/?url=")),
        "{url}"
    );
    let (code, page) = get(&format!("http://127.0.0.1:{port}/"));
    assert_eq!(code, 200);
    assert!(
        String::from_utf8_lossy(&page).contains("<html"),
        "the viewer's page"
    );
    let (code, wasm) = get(&format!("http://127.0.0.1:{port}/re_viewer_bg.wasm"));
    assert!(
        code == 200 && wasm.len() > 1_000_000,
        "the built viewer is served"
    );
    let (code, rrd) = get(&format!("http://127.0.0.1:{}/recording/0.rrd", port + 1));
    assert_eq!(code, 200);
    assert_eq!(
        rrd,
        std::fs::read(out.join("report.rrd")).expect("report"),
        "the folder's report"
    );
    assert_eq!(
        get(&format!("http://127.0.0.1:{}/recording/7.rrd", port + 1)).0,
        404
    );
    // The recordings may be read by the viewer's own page only, not by any page the
    // browser has open.
    let recording = format!("http://127.0.0.1:{}/recording/0.rrd", port + 1);
    let viewer = format!("http://127.0.0.1:{port}");
    let (_, head, _) = get_from(&recording, Some(&viewer));
    let allow = |head: &str| {
        head.lines()
            .find_map(|l| l.strip_prefix("Access-Control-Allow-Origin: "))
            .map(str::to_string)
    };
    assert_eq!(allow(&head), Some(viewer.clone()), "{head}");
    for other in ["http://evil.example", "http://127.0.0.1:8000", "null"] {
        let (code, head, _) = get_from(&recording, Some(other));
        assert_eq!(code, 200);
        assert_eq!(allow(&head), None, "{other}: {head}");
    }
    assert_eq!(
        allow(&get_from(&recording, None).1),
        None,
        "no Origin, no CORS"
    );
    // The same ports again: refused, naming the port.
    let e = lmbope_err(&[
        "view",
        out.to_str().expect("utf-8"),
        "--port",
        &port.to_string(),
    ]);
    assert!(e.contains("in use") && e.contains(&port.to_string()), "{e}");
    browser_check(&url, d);
    // Ctrl-C: the servers close and the process exits 0.
    let mut served = served;
    let pid = served.0.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .expect("kill")
            .success()
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let status = loop {
        if let Some(st) = served.0.try_wait().expect("wait") {
            break st;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "view did not stop on SIGINT"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(status.success(), "{status:?}");
    drop(served);
    // A recording cut short (a killed run's .partial): served as far as it goes, with a note.
    let bytes = std::fs::read(out.join("report.rrd")).expect("report");
    let cut = d.join("cut.rrd.partial");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let port = free_ports(&[port]);
    let o = view_for_a_second(&cut, port);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("still being written or was cut short") && err.contains("cut.rrd.partial"),
        "{err}"
    );
    let e = lmbope_err(&["view", d.join("nothing").to_str().expect("utf-8")]);
    assert!(e.contains("no such recording"), "{e}");
    // A finished recording's name on a file cut short, or on a file that is no recording at
    // all, is refused; so is a cell's recording that links out of the folder.
    let cut_final = d.join("cut.rrd");
    std::fs::write(&cut_final, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let e = lmbope_err(&["view", cut_final.to_str().expect("utf-8")]);
    assert!(e.contains("cut short") && e.contains("not served"), "{e}");
    let foreign = d.join("hello.rrd");
    std::fs::write(&foreign, "hello").expect("write");
    for f in [foreign.as_path(), Path::new("/etc/passwd")] {
        let e = lmbope_err(&["view", f.to_str().expect("utf-8")]);
        assert!(e.contains("not a Rerun recording"), "{}: {e}", f.display());
    }
    let linked = d.join("linked");
    std::fs::create_dir_all(linked.join("cells/x")).expect("mkdir");
    std::os::unix::fs::symlink(out.join("report.rrd"), linked.join("cells/x/recording.rrd"))
        .expect("symlink");
    let o = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(["view", linked.to_str().expect("utf-8")])
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("leads out of") && err.contains("no report.rrd"),
        "{err}"
    );
    // A report over a cell whose recording was cut short draws its tab from result.json and
    // says so, naming the file.
    let cell = std::fs::read_dir(out.join("cells"))
        .expect("cells")
        .next()
        .expect("a cell")
        .expect("entry")
        .path()
        .join("recording.rrd");
    let whole = std::fs::read(&cell).expect("recording");
    std::fs::write(&cell, &whole[..whole.len() / 2]).expect("cut");
    let o = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(["experiment", "report", out.to_str().expect("utf-8")])
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("cut short") && err.contains("recording.rrd") && err.contains("result.json"),
        "{err}"
    );
    // report.rrd is now newer than every cell: no staleness warning; a cell finished after
    // it is named.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let result = cell.with_file_name("result.json");
    let text = std::fs::read(&result).expect("result");
    std::fs::write(&result, text).expect("touch");
    std::fs::write(&cell, &whole).expect("restore");
    let port = free_ports(&[port]);
    let o = view_for_a_second(&out, port);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("older than 1 finished cell"), "{err}");
}

/// What `scripts/web_viewer_check.py` saw of the page at `url` within `wait` seconds: its JSON
/// (`viewport_colors`: distinct colours in the viewer's central panel, 1 while it shows
/// nothing). None, saying why, without Chromium or playwright (`.ci/run` installs Chromium;
/// `make rrd-venv` installs playwright).
fn browser_view(url: &str, dir: &Path, wait: u32) -> Option<serde_json::Value> {
    let py = match std::env::var("LMBOPE_RRD_PYTHON") {
        Ok(p) => p,
        Err(_) => {
            eprintln!("SKIPPED: the browser check needs LMBOPE_RRD_PYTHON (make test sets it)");
            return None;
        }
    };
    if !Path::new("/usr/bin/chromium").exists() {
        eprintln!("SKIPPED: the browser check needs /usr/bin/chromium (apt-get install chromium)");
        return None;
    }
    let has_playwright = Command::new(&py)
        .args(["-c", "import playwright"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_playwright {
        eprintln!("SKIPPED: the browser check needs playwright in {py} (make rrd-venv)");
        return None;
    }
    let png = dir.join("viewer.png");
    let out = Command::new(&py)
        .arg(repo().join("scripts/web_viewer_check.py"))
        .args([url, png.to_str().expect("utf-8"), &wait.to_string()])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["title"], "Rerun Viewer");
    Some(v)
}

/// Headless Chromium opens the page; its viewport must show the drawn blueprint (hundreds of
/// colours in the central panel, which stays blank while no recording is drawn).
fn browser_check(url: &str, dir: &Path) {
    if let Some(v) = browser_view(url, dir, 120) {
        assert!(
            v["viewport_colors"].as_u64().is_some_and(|n| n > 100),
            "the viewer drew nothing in {}s: {v}",
            v["waited_s"]
        );
    }
}

/// The browser check cannot pass an empty viewer: a recording that holds nothing to draw (its
/// properties only) leaves the viewport blank, and the check says so.
#[test]
fn the_browser_check_sees_an_empty_viewer_as_empty() {
    let t = tempfile::tempdir().expect("tmp");
    let path = t.path().join("empty.rrd");
    let layout = lmbope_viz::Layout {
        figures: Vec::new(),
        tables: Vec::new(),
        cells: Vec::new(),
        summaries: Vec::new(),
        timeline: None,
    };
    let rec = lmbope_viz::Recorder::create(&path, "empty", &layout).expect("recorder");
    rec.log_properties("provenance", &[("host", "test".to_string())]);
    rec.finish().expect("finished");
    let port = free_ports(&[]);
    let (_served, url) = serve(&path, port);
    if let Some(v) = browser_view(&url, t.path(), 20) {
        assert!(
            v["viewport_colors"].as_u64().is_some_and(|n| n < 10),
            "an empty recording passed for a drawn one: {v}"
        );
    }
}
