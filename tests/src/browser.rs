//! Real headless Chromium driven over WebDriver, for the browser tests and the human-latency bench
//! (Debian's `chromium` and `chromium-driver`; `.ci/run` installs them when missing). A browser
//! that cannot start is an error, never a skip.

use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::actions::{InputSource, KeyAction, KeyActions};

use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder};

/// Headless Chromium under its own chromedriver, stopped on drop.
pub struct Browser {
    driver: Child,
    /// The WebDriver client.
    pub client: Client,
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Waits until something listens on `port`.
pub fn wait_for_port(port: u16, within: Duration) {
    let until = Instant::now() + within;
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < until,
            "nothing listens on port {port} after {within:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

impl Browser {
    /// Starts chromedriver and a headless Chromium session; panics if either cannot start.
    pub async fn start() -> Browser {
        Self::try_start().await.unwrap_or_else(|e| panic!("{e}"))
    }

    /// Starts chromedriver and a headless Chromium; an error says what failed to start.
    pub async fn try_start() -> Result<Browser, String> {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| {
                format!("starting chromedriver ({e}); on Debian: apt-get install chromium chromium-driver")
            })?;
        wait_for_port(port, Duration::from_secs(20));
        let caps = serde_json::json!({
            "goog:chromeOptions": {
                "binary": "/usr/bin/chromium",
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                         "--disable-dev-shm-usage", "--window-size=1100,800"],
            }
        });
        let caps = caps.as_object().cloned().unwrap_or_default();
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        let client = ClientBuilder::new(connector)
            .capabilities(caps)
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
            .map_err(|e| format!("starting headless chromium through chromedriver: {e}"))?;
        Ok(Browser { driver, client })
    }

    /// Presses (`down`) or releases a key, as a person's keyboard would.
    pub async fn key(&self, key: Key, down: bool) {
        let value: char = key.into();
        let action = if down {
            KeyAction::Down { value }
        } else {
            KeyAction::Up { value }
        };
        self.client
            .perform_actions(KeyActions::new("keyboard".into()).then(action))
            .await
            .expect("a key action");
    }

    /// Evaluates `script` (a function body that returns a value) in the page.
    pub async fn eval(&self, script: &str) -> serde_json::Value {
        self.client
            .execute(script, Vec::new())
            .await
            .expect("running a script in the page")
    }

    /// Waits until `script` returns true.
    pub async fn wait_until(&self, script: &str, within: Duration) {
        let until = Instant::now() + within;
        while self.eval(script).await != serde_json::Value::Bool(true) {
            assert!(
                Instant::now() < until,
                "not true within {within:?}: {script}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Closes the browser and stops chromedriver.
    pub async fn close(mut self) {
        let _ = self.client.clone().close().await;
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// `GET path` on loopback `port`, the body as JSON.
pub fn get_json(port: u16, path: &str) -> serde_json::Value {
    use std::io::{Read, Write};
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connecting");
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").expect("sending");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("reading");
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{path}: {e}: {text}"))
}

/// Milliseconds since the Unix epoch (the clock of `advice.csv`'s `wall_ms`).
pub fn epoch_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
