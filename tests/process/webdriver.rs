//! A small W3C WebDriver client over the tests' HTTP helper, driving Debian's Chromium through
//! `chromedriver` (both installed by `tools/setup-peers`): the handful of commands the studio's
//! end-to-end test needs, each a JSON request to the driver.

use super::{http, wait_for};
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The key W3C WebDriver names an element reference by.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// A `chromedriver` process and one headless Chromium session.
pub struct Browser {
    driver: Child,
    addr: String,
    session: String,
    _profile: tempfile::TempDir,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl Browser {
    /// Starts the driver and a browser with a fresh profile and a window of `width` x `height`.
    pub fn start(width: u32, height: u32) -> Self {
        let chromedriver = Path::new("/usr/bin/chromedriver");
        assert!(
            chromedriver.exists() && Path::new("/usr/bin/chromium").exists(),
            "Chromium and ChromeDriver are missing: run `bash tools/setup-peers` (it installs \
             the Debian packages chromium and chromium-driver)"
        );
        let port = free_port();
        let driver = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let addr = format!("127.0.0.1:{port}");
        wait_for("chromedriver", Duration::from_secs(30), || {
            std::net::TcpStream::connect(&addr).is_ok()
        });
        let profile = tempfile::tempdir().unwrap();
        // Without the networking flags Chromium keeps calling out to hosts a closed network
        // refuses; SwiftShader gives WebGL without a GPU.
        let args = [
            "--headless=new".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--enable-unsafe-swiftshader".into(),
            "--use-angle=swiftshader".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--disable-dev-shm-usage".into(),
            format!("--window-size={width},{height}"),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        let capabilities = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": { "binary": "/usr/bin/chromium", "args": args },
        } } });
        let mut browser = Self {
            driver,
            addr,
            session: String::new(),
            _profile: profile,
        };
        let reply = browser.command("POST", "/session", &capabilities);
        browser.session = reply["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {reply}"))
            .to_string();
        browser
    }

    /// One driver command; returns its `value`, panicking with the driver's error otherwise.
    fn command(&self, method: &str, path: &str, body: &Value) -> Value {
        let body = if method == "GET" || method == "DELETE" {
            String::new()
        } else {
            body.to_string()
        };
        let (status, reply) = http(&self.addr, method, path, &[], &body);
        let reply: Value = serde_json::from_str(&reply)
            .unwrap_or_else(|e| panic!("{method} {path}: {e}: {reply}"));
        assert_eq!(status, 200, "{method} {path}: {reply}");
        reply["value"].clone()
    }

    fn session_command(&self, method: &str, path: &str, body: Value) -> Value {
        self.command(method, &format!("/session/{}{path}", self.session), &body)
    }

    /// Opens `url`.
    pub fn goto(&self, url: &str) {
        self.session_command("POST", "/url", json!({ "url": url }));
    }

    /// The first element matching the CSS `selector`, if any.
    pub fn find(&self, selector: &str) -> Option<String> {
        let found = self.session_command(
            "POST",
            "/elements",
            json!({ "using": "css selector", "value": selector }),
        );
        found.as_array()?.first()?[ELEMENT]
            .as_str()
            .map(String::from)
    }

    /// Waits up to `timeout` for an element matching `selector`.
    pub fn wait(&self, selector: &str, timeout: Duration) -> String {
        let mut found = None;
        wait_for(selector, timeout, || {
            found = self.find(selector);
            found.is_some()
        });
        found.unwrap()
    }

    /// Waits up to `timeout` until `script` (a function body) returns true.
    pub fn wait_until(&self, what: &str, script: &str, timeout: Duration) {
        wait_for(what, timeout, || self.run(script, json!([])) == json!(true));
    }

    /// Waits up to `timeout` for an element matching `selector` and clicks it, finding it again
    /// when the page replaced it between the two (a list that re-renders as jobs move on).
    pub fn click_on(&self, selector: &str, timeout: Duration) {
        wait_for(selector, timeout, || {
            self.find(selector).is_some_and(|element| {
                let path = format!("/session/{}/element/{element}/click", self.session);
                http(&self.addr, "POST", &path, &[], "{}").0 == 200
            })
        });
    }

    /// A mouse click `dx`, `dy` pixels from the centre of `element`, as a user's would be:
    /// pointer events at that spot.
    pub fn click_at(&self, element: &str, dx: i64, dy: i64) {
        let mouse = json!({
            "type": "pointer",
            "id": "mouse",
            "parameters": { "pointerType": "mouse" },
            "actions": [
                { "type": "pointerMove", "origin": { ELEMENT: element }, "x": dx, "y": dy },
                { "type": "pointerDown", "button": 0 },
                { "type": "pointerUp", "button": 0 },
            ],
        });
        self.session_command("POST", "/actions", json!({ "actions": [mouse] }));
    }

    /// A mouse drag between two points of the viewport, in steps, as a hand would make it.
    pub fn drag(&self, from: (f64, f64), to: (f64, f64)) {
        let at = |t: f64| {
            json!({
                "type": "pointerMove", "origin": "viewport", "duration": 20,
                "x": (from.0 + (to.0 - from.0) * t).round() as i64,
                "y": (from.1 + (to.1 - from.1) * t).round() as i64,
            })
        };
        let mut actions = vec![at(0.0), json!({ "type": "pointerDown", "button": 0 })];
        actions.extend((1..=8).map(|i| at(f64::from(i) / 8.0)));
        actions.push(json!({ "type": "pointerUp", "button": 0 }));
        let mouse = json!({
            "type": "pointer",
            "id": "mouse",
            "parameters": { "pointerType": "mouse" },
            "actions": actions,
        });
        self.session_command("POST", "/actions", json!({ "actions": [mouse] }));
    }

    /// Waits up to `timeout` for an element matching `selector` and reads its rendered text,
    /// finding it again when the page replaced it between the two (a page that re-renders as
    /// its job's events arrive).
    pub fn text(&self, selector: &str, timeout: Duration) -> String {
        let mut text = None;
        wait_for(selector, timeout, || {
            text = self.find(selector).and_then(|element| {
                let path = format!("/session/{}/element/{element}/text", self.session);
                let (status, reply) = http(&self.addr, "GET", &path, &[], "");
                let reply: Value = serde_json::from_str(&reply).ok()?;
                (status == 200).then(|| reply["value"].as_str().unwrap_or_default().to_string())
            });
            text.is_some()
        });
        text.unwrap()
    }

    /// An element as a script argument.
    pub fn arg(element: &str) -> Value {
        json!({ ELEMENT: element })
    }

    /// Runs `script` (a function body; its `arguments` are `args`) and returns its result.
    pub fn run(&self, script: &str, args: Value) -> Value {
        self.session_command(
            "POST",
            "/execute/sync",
            json!({ "script": script, "args": args }),
        )
    }

    /// A PNG of the whole window.
    pub fn screenshot(&self) -> Vec<u8> {
        let data = self.session_command("GET", "/screenshot", json!({}));
        base64_decode(data.as_str().expect("screenshot data"))
    }

    /// A PNG of one element.
    pub fn element_screenshot(&self, element: &str) -> Vec<u8> {
        let data =
            self.session_command("GET", &format!("/element/{element}/screenshot"), json!({}));
        base64_decode(data.as_str().expect("screenshot data"))
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let path = format!("/session/{}", self.session);
            let _ = std::panic::catch_unwind(|| http(&self.addr, "DELETE", &path, &[], ""));
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Standard base64, as the driver sends screenshots.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let digits: Vec<u8> = text
        .bytes()
        .filter(|c| !c.is_ascii_whitespace() && *c != b'=')
        .map(value)
        .collect();
    let mut out = Vec::with_capacity(digits.len() * 3 / 4);
    for chunk in digits.chunks(4) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, d)| n | u32::from(*d) << (18 - 6 * i));
        out.extend(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}
