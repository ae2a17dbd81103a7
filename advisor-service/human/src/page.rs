//! The human node's HTTP routes: the page (HTML, script and style all served from the binary),
//! the runs as JSON, and one WebSocket per open page.

use std::sync::Arc;

use axum::Router;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;

use crate::hub::Shared;
use crate::web::{forbidden, token_ok};

const PAGE: &str = include_str!("../assets/human.html");

#[derive(Clone)]
struct App {
    shared: Arc<Shared>,
    token: Arc<str>,
}

#[derive(Deserialize)]
struct Params {
    token: Option<String>,
    run: Option<String>,
}

/// What a page may send.
#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
enum FromPage {
    /// The key held now (`null`: none).
    Key {
        action: Option<u8>,
    },
    Pause,
    Resume,
    /// Multiply the pace by `factor`.
    Pace {
        factor: f64,
    },
}

/// The page's routes (`/`, `/api/runs`, `/ws`), each behind `token`.
pub fn router(shared: Arc<Shared>, token: &str) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/runs", get(runs))
        .route("/ws", get(socket))
        .with_state(App {
            shared,
            token: token.into(),
        })
}

async fn page(State(app): State<App>, Query(p): Query<Params>) -> Response {
    if !token_ok(&app.token, p.token.as_deref()) {
        return forbidden();
    }
    Html(PAGE).into_response()
}

async fn runs(State(app): State<App>, Query(p): Query<Params>) -> Response {
    if !token_ok(&app.token, p.token.as_deref()) {
        return forbidden();
    }
    let hub = app.shared.lock();
    let runs: Vec<serde_json::Value> = hub.runs.iter().map(|r| r.status_json(hub.env)).collect();
    axum::Json(serde_json::json!({ "runs": runs, "rejected": hub.rejects.to_map() }))
        .into_response()
}

async fn socket(
    State(app): State<App>,
    Query(p): Query<Params>,
    upgrade: WebSocketUpgrade,
) -> Response {
    if !token_ok(&app.token, p.token.as_deref()) {
        return forbidden();
    }
    let slot = {
        let hub = app.shared.lock();
        match &p.run {
            Some(name) => hub.runs.iter().position(|r| &r.name == name),
            None => (!hub.runs.is_empty()).then_some(0),
        }
    };
    let Some(slot) = slot else {
        return (
            axum::http::StatusCode::NOT_FOUND,
            "no human run of that name\n",
        )
            .into_response();
    };
    upgrade.on_upgrade(move |ws| serve_page(ws, app.shared, slot))
}

/// One open page: the hub's texts go out, the page's keys and controls come in; a closed or
/// broken socket is the page leaving.
async fn serve_page(ws: WebSocket, shared: Arc<Shared>, slot: usize) {
    let (mut sink, mut incoming) = ws.split();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let id = shared.page_opened(slot, tx);
    let outgoing = tokio::spawn(async move {
        while let Some(text) = rx.recv().await {
            if sink.send(Message::Text(text.into())).await.is_err() {
                break;
            }
        }
    });
    while let Some(Ok(msg)) = incoming.next().await {
        let Message::Text(text) = msg else {
            if matches!(msg, Message::Close(_)) {
                break;
            }
            continue;
        };
        // Anything a page sends that is not one of ours is ignored.
        let Ok(m) = serde_json::from_str::<FromPage>(text.as_str()) else {
            tracing::debug!("ignoring a page message: {}", text.as_str());
            continue;
        };
        shared.from_page(slot, |seat, now| match m {
            FromPage::Key { action } => seat.key(action, now),
            FromPage::Pause => seat.set_paused(true),
            FromPage::Resume => seat.set_paused(false),
            FromPage::Pace { factor } => seat.change_pace(factor),
        });
    }
    shared.page_closed(slot, id);
    outgoing.abort();
}
