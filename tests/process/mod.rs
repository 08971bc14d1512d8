//! Helpers of the tests that run the binary as processes (`daemon.rs`, `studio.rs`): the
//! binary, a `spaghetti serve` daemon on loopback, one-shot HTTP requests. Each test binary
//! uses some of them.
#![allow(dead_code)]

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub mod webdriver;

pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_spaghetti"));
    c.env("RUST_LOG", "warn")
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// A `spaghetti serve` process and the address it listens on.
pub struct Daemon {
    pub child: Child,
    pub addr: String,
}

impl Daemon {
    pub fn start(data: &Path, extra: &[&str]) -> Self {
        let mut child = bin()
            .args(["serve", "--listen", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(["--input-root", "examples"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("daemon starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Self { child, addr }
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill(); // SIGKILL
        let _ = self.child.wait();
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.kill();
    }
}

/// One HTTP/1.1 request with `Connection: close`; returns the status and the body as text.
pub fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> (u16, String) {
    let (status, _, body) = http_bytes(addr, method, path, headers, body.as_bytes());
    (status, String::from_utf8_lossy(&body).into_owned())
}

/// One HTTP/1.1 request with `Connection: close`; returns the status, the header lines
/// (lowercase) and the body, read to its `Content-Length` when it has one (a server may keep
/// the connection open regardless), else to the end, and de-chunked.
pub fn http_bytes(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if !headers
        .iter()
        .any(|(k, _)| k.eq_ignore_ascii_case("content-type"))
    {
        req.push_str("Content-Type: application/json\r\n");
    }
    req.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
    let mut request = req.into_bytes();
    request.extend_from_slice(body);
    s.write_all(&request).unwrap();
    let mut raw = Vec::new();
    let mut chunk = [0u8; 64 * 1024];
    let mut head_end = None;
    let mut expected = None;
    loop {
        if head_end.is_none()
            && let Some(end) = raw.windows(4).position(|w| w == b"\r\n\r\n")
        {
            head_end = Some(end);
            let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
            expected = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .and_then(|n| n.trim().parse::<usize>().ok())
                .map(|n| end + 4 + n);
        }
        if expected.is_some_and(|n| raw.len() >= n) {
            break;
        }
        let n = s.read(&mut chunk).unwrap();
        if n == 0 {
            break;
        }
        raw.extend_from_slice(&chunk[..n]);
    }
    let end = head_end.expect("a response head");
    let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
    let status: u16 = head[9..12].parse().unwrap();
    let body = raw[end + 4..].to_vec();
    let body = if head.contains("transfer-encoding: chunked") {
        dechunk(&body)
    } else {
        body
    };
    (status, head, body)
}

fn dechunk(mut body: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(at) = body.windows(2).position(|w| w == b"\r\n") {
        let size = String::from_utf8_lossy(&body[..at]);
        let n = usize::from_str_radix(size.trim(), 16).unwrap_or(0);
        if n == 0 {
            break;
        }
        let rest = &body[at + 2..];
        out.extend_from_slice(&rest[..n]);
        body = &rest[n + 2..];
    }
    out
}

pub fn json_of(body: &str) -> Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

pub fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A new, empty database `name` on the test PostgreSQL server (started by `tools/test`, its
/// URL in `SPAGHETTI_TEST_POSTGRES`), and its URL. Works from sync and async tests alike.
pub fn postgres_database(name: &str) -> String {
    let server = std::env::var("SPAGHETTI_TEST_POSTGRES").expect(
        "SPAGHETTI_TEST_POSTGRES is not set: run the tests through tools/test, which starts a \
         throwaway PostgreSQL (tools/postgres)",
    );
    let name = name
        .to_lowercase()
        .replace(|c: char| !c.is_ascii_alphanumeric(), "_");
    std::thread::spawn(move || {
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(spaghetti::jobs::postgres::create_database(&server, &name))
            .unwrap()
    })
    .join()
    .unwrap()
}
