//! `lmbope view PATH`: serves recordings in Rerun's web viewer from this machine, so that a
//! user without a desktop here opens them in a local browser (through `ssh -L`). Two HTTP
//! servers: the viewer's own files (`re_web_viewer_server`, which ships the built viewer), and
//! the recordings at `/recording/<i>.rrd`, read from disk at each request, so a recording still
//! being written shows as far as it goes. The viewer's URL names each recording (`?url=`).

use std::path::{Path, PathBuf};

use crate::output::outln;
use anyhow::{Context, Result, bail};
use clap::Args;

/// Arguments of `view`.
#[derive(Args)]
pub struct ViewArgs {
    /// A recording (`.rrd`, or a `.rrd.partial` still being written), or an experiment's output
    /// folder (its report.rrd, else every cell's recording).
    path: PathBuf,
    /// Port of the viewer; the recordings are served on the next one.
    #[arg(long, default_value_t = 9090)]
    port: u16,
    /// Address to listen on: 127.0.0.1 keeps the servers to this machine (reach them with
    /// `ssh -L 9090:127.0.0.1:9090 -L 9091:127.0.0.1:9091 HOST`); 0.0.0.0 opens them to the
    /// network.
    #[arg(long, default_value = "127.0.0.1")]
    bind: String,
    /// Serve for this many seconds, then exit 0 (for scripts and tests); default: until
    /// Ctrl-C.
    #[arg(long)]
    serve_secs: Option<u64>,
}

/// Whether `p` is a recording still being written (`NAME.rrd.partial`).
fn is_partial(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "partial")
}

/// Why `f` is not served, if it is not: a file that is not a Rerun recording, or a finished
/// recording (`.rrd`) cut short. A recording still being written (`.rrd.partial`) is served as
/// far as it goes, with a note.
fn refusal(f: &Path) -> Result<Option<String>> {
    let (n, stop) = lmbope_viz::recording_extent(f)?;
    if n == 0 {
        return Ok(Some(format!(
            "not a Rerun recording ({})",
            stop.unwrap_or_else(|| "no messages".into())
        )));
    }
    let problem = lmbope_viz::recording_problem(f)?;
    if is_partial(f) {
        if problem.is_some() || stop.is_some() {
            eprintln!(
                "note: {} is still being written or was cut short ({n} messages read{}): the \
                 viewer shows what is there; reload the page for more",
                f.display(),
                stop.map_or(String::new(), |why| format!(", then: {why}"))
            );
        }
        return Ok(None);
    }
    Ok(match (problem, stop) {
        (None, None) => None,
        (Some(p), _) => Some(format!(
            "{p}; {n} messages read (a recording still being written is named .rrd.partial)"
        )),
        (None, Some(why)) => Some(format!("cut short after {n} messages: {why}")),
    })
}

/// The recordings of `path`: the file itself, or a folder's report.rrd, else its cells'. Of a
/// folder only files inside it are served (a link that leads out of it is not followed), and
/// only whole recordings or ones still being written.
fn recordings(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        if let Some(why) = refusal(path)? {
            bail!("{}: {why}; not served", path.display());
        }
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        bail!("{}: no such recording or folder", path.display());
    }
    let root = path
        .canonicalize()
        .with_context(|| format!("resolving {}", path.display()))?;
    let served = |p: &Path| -> Result<bool> {
        let inside = p.canonicalize().is_ok_and(|c| c.starts_with(&root));
        if !inside {
            eprintln!(
                "warning: {} leads out of {} (a link): not served",
                p.display(),
                path.display()
            );
            return Ok(false);
        }
        if let Some(why) = refusal(p)? {
            eprintln!("warning: {}: {why}; not served", p.display());
            return Ok(false);
        }
        Ok(true)
    };
    for name in ["report.rrd", "report.rrd.partial"] {
        let p = path.join(name);
        if p.is_file() && served(&p)? {
            warn_if_stale(path, &p);
            return Ok(vec![p]);
        }
    }
    let mut found = Vec::new();
    let cells = path.join("cells");
    if let Ok(entries) = std::fs::read_dir(&cells) {
        for e in entries.flatten() {
            for name in ["recording.rrd", "recording.rrd.partial"] {
                let p = e.path().join(name);
                if p.is_file() {
                    if served(&p)? {
                        found.push(p);
                    }
                    break;
                }
            }
        }
    }
    found.sort();
    if found.is_empty() {
        bail!(
            "{}: no report.rrd and no cells/*/recording.rrd to serve in this folder",
            path.display()
        );
    }
    Ok(found)
}

/// Warns when cells finished after `report` was written: it does not show them.
fn warn_if_stale(folder: &Path, report: &Path) {
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let Some(written) = modified(report) else {
        return;
    };
    let newer = std::fs::read_dir(folder.join("cells"))
        .map(|rd| {
            rd.flatten()
                .filter(|e| modified(&e.path().join("result.json")).is_some_and(|t| t > written))
                .count()
        })
        .unwrap_or(0);
    if newer > 0 {
        eprintln!(
            "warning: {} is older than {newer} finished cell(s), which it does not show; \
             `lmbope experiment report {}` brings it up to date",
            report.display(),
            folder.display()
        );
    }
}

/// The `Origin` of a request, when it is the viewer's own (the viewer's port, on this machine
/// or the address the servers listen on), so that no other web page the browser has open can
/// read the recordings.
fn viewer_origin(
    req: &tiny_http::Request,
    viewer_port: u16,
    bind: std::net::IpAddr,
) -> Option<String> {
    let origin = req
        .headers()
        .iter()
        .find(|h| h.field.equiv("Origin"))?
        .value
        .as_str();
    let (host, port) = origin.strip_prefix("http://")?.rsplit_once(':')?;
    if port.parse::<u16>().ok()? != viewer_port {
        return None;
    }
    let local = ["127.0.0.1", "localhost", "[::1]"].contains(&host);
    let bound = host == bind.to_string() || host == format!("[{bind}]");
    (local || bound || bind.is_unspecified()).then(|| origin.to_string())
}

/// Percent-encodes a URL for a query value.
fn encode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Runs `view`.
pub fn run(a: ViewArgs) -> Result<()> {
    let files = recordings(&a.path)?;
    let data_port = a
        .port
        .checked_add(1)
        .context("--port: the recordings need the next port too; choose a lower one")?;
    let bind: std::net::IpAddr = a
        .bind
        .parse()
        .with_context(|| format!("--bind '{}': not an IP address", a.bind))?;
    let data = tiny_http::Server::http((bind, data_port)).map_err(|e| {
        anyhow::anyhow!(
            "{bind}:{data_port} (the recordings' port, --port {} + 1): {e}; is it in use? \
             choose another --port",
            a.port
        )
    })?;
    let viewer = re_web_viewer_server::WebViewerServer::new(
        &a.bind,
        re_web_viewer_server::WebViewerServerPort(a.port),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "{bind}:{} (the viewer's port): {e}; is it in use? choose another --port",
            a.port
        )
    })?;
    let host = if bind.is_unspecified() {
        eprintln!(
            "note: listening on every address; a browser on another machine needs this \
             machine's address in place of 127.0.0.1, in both places of the URL"
        );
        "127.0.0.1".to_string()
    } else {
        bind.to_string()
    };
    let query: Vec<String> = (0..files.len())
        .map(|i| {
            format!(
                "url={}",
                encode(&format!("http://{host}:{data_port}/recording/{i}.rrd"))
            )
        })
        .collect();
    outln!("{}/?{}", viewer.server_url(), query.join("&"));
    eprintln!(
        "serving {} recording(s) of {} (Ctrl-C stops; from another machine: ssh -L {p}:127.0.0.1:{p} -L {d}:127.0.0.1:{d} THIS_HOST)",
        files.len(),
        a.path.display(),
        p = a.port,
        d = data_port
    );
    let deadline = a
        .serve_secs
        .map(|s| std::time::Instant::now() + std::time::Duration::from_secs(s));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    loop {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            eprintln!("stopped");
            return Ok(());
        }
        if deadline.is_some_and(|d| std::time::Instant::now() >= d) {
            return Ok(());
        }
        let Some(req) = data.recv_timeout(std::time::Duration::from_millis(200))? else {
            continue;
        };
        let url = req.url().to_string();
        let index = url
            .strip_prefix("/recording/")
            .and_then(|s| s.strip_suffix(".rrd"))
            .and_then(|s| s.parse::<usize>().ok());
        let header = |k: &str, v: &str| {
            tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes())
                .map_err(|()| anyhow::anyhow!("header {k}"))
        };
        let mut headers = vec![header("Vary", "Origin")?];
        if let Some(origin) = viewer_origin(&req, a.port, bind) {
            headers.push(header("Access-Control-Allow-Origin", &origin)?);
        }
        let mut response = match index.and_then(|i| files.get(i)) {
            // Read at each request: a recording still being written serves what is there.
            Some(f) => match std::fs::read(f) {
                Ok(bytes) => tiny_http::Response::from_data(bytes),
                Err(e) => tiny_http::Response::from_string(format!("{}: {e}", f.display()))
                    .with_status_code(500),
            },
            None => tiny_http::Response::from_string(format!("no recording at {url}"))
                .with_status_code(404),
        };
        for h in headers {
            response.add_header(h);
        }
        // A browser that went away mid-transfer is no reason to stop serving.
        let _ = req.respond(response);
    }
}
