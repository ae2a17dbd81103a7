//! What the human node's page and the launcher's dashboard share: the access token, binding
//! the listener (loopback unless asked otherwise), and the page's URL.

use std::net::SocketAddr;

use anyhow::{Context, Result, bail};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

/// A fresh token: 16 bytes from the operating system's generator, in hex.
pub fn new_token() -> Result<String> {
    bpa_protocol::credentials::random_hex(16).context("reading /dev/urandom for the page's token")
}

/// Whether `given` is the token, compared in time that does not depend on where they differ.
pub fn token_ok(expected: &str, given: Option<&str>) -> bool {
    let Some(given) = given else { return false };
    let (a, b) = (expected.as_bytes(), given.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The answer to a request without the right token.
pub fn forbidden() -> Response {
    (
        StatusCode::FORBIDDEN,
        "this page needs the token of the URL that was printed when it started (?token=…)\n",
    )
        .into_response()
}

/// Binds `addr`. Anything but a loopback address needs `allow_remote` (the page is then
/// reachable from other machines, guarded by its token alone), and a warning is printed.
pub async fn bind(
    addr: SocketAddr,
    allow_remote: bool,
    what: &str,
) -> Result<tokio::net::TcpListener> {
    if !addr.ip().is_loopback() {
        if !allow_remote {
            bail!(
                "{what}: {addr} is not a loopback address; pass --allow-remote to serve the page to other machines"
            );
        }
        bpa_protocol::errln!(
            "warning: {what} listens on {addr}: any machine that can reach it and knows the token can use it"
        );
    }
    tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("{what}: listening on {addr}"))
}

/// `http://ADDR/?token=T`.
pub fn url(addr: SocketAddr, token: &str) -> String {
    format!("http://{addr}/?token={token}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_fresh_hex_and_compared_exactly() {
        let (a, b) = (new_token().unwrap(), new_token().unwrap());
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
        assert!(token_ok(&a, Some(&a)));
        assert!(!token_ok(&a, Some(&b)));
        assert!(!token_ok(&a, Some(&a[..31])));
        assert!(!token_ok(&a, None));
    }

    #[test]
    fn only_loopback_without_the_flag() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let err = rt
            .block_on(bind(([0, 0, 0, 0], 0).into(), false, "the page"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("--allow-remote"), "{err}");
        assert!(
            rt.block_on(bind(([127, 0, 0, 1], 0).into(), false, "the page"))
                .is_ok()
        );
        assert!(
            rt.block_on(bind(([0, 0, 0, 0], 0).into(), true, "the page"))
                .is_ok()
        );
    }
}
