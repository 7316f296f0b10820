//! The monitor's web server: the page (embedded in the binary), the JSON API and the event
//! stream, every request checked by the [`Guard`] first.
//!
//! | route | |
//! |---|---|
//! | `GET /` | the page (`page/`: HTML, script and style, nothing fetched from elsewhere) |
//! | `GET /api/status` | the last values, the link's health, the recording |
//! | `GET /api/history` | the decimated history (`[t_s, |P|, δ, A, state]` per 0.1 s bin) |
//! | `GET /api/events` | server-sent events, ten a second: the status and the new bins (all of them in the first) |
//! | `GET /api/settings` | the board's settings, flat, with the protocol's keys |
//! | `POST /api/settings` | a JSON object of changes, applied all or none by the board |
//! | `GET /api/keys` | each key's unit, what it takes, its range and its doc comment |
//! | `POST /api/recording` | `{"recording": true}` starts recording, `false` stops |

use super::guard::Guard;
use super::receiver::Request;
use super::state::Shared;
use crate::commands::board::{one_command, parse_setting, refusal_message};
use crate::link::settings_json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::{Request as HttpRequest, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{Next, from_fn_with_state};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use echolock_board::wire::Outcome;
use echolock_protocol::Command;
use serde_json::{Value, json};
use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::time::Duration;

/// What the handlers share.
pub struct App {
    /// The monitor's state.
    pub shared: Arc<Shared>,
    /// Requests to the link thread.
    pub requests: Sender<Request>,
    /// Who may ask.
    pub guard: Guard,
    /// Set when the monitor stops (the event streams end).
    pub stop: Arc<AtomicBool>,
}

/// Largest request body accepted (bytes): a settings change is a few hundred.
const MAX_BODY_BYTES: usize = 64 * 1024;
/// The event stream's period.
const EVENT_EVERY: Duration = Duration::from_millis(100);

const INDEX_HTML: &str = include_str!("page/index.html");
const MONITOR_JS: &str = include_str!("page/monitor.js");
const MONITOR_CSS: &str = include_str!("page/monitor.css");

/// The router of the monitor.
pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { page("text/html; charset=utf-8", INDEX_HTML) }),
        )
        .route(
            "/monitor.js",
            get(|| async { page("text/javascript; charset=utf-8", MONITOR_JS) }),
        )
        .route(
            "/monitor.css",
            get(|| async { page("text/css; charset=utf-8", MONITOR_CSS) }),
        )
        .route("/api/status", get(status))
        .route("/api/history", get(history))
        .route("/api/events", get(events))
        .route("/api/keys", get(keys))
        .route("/api/settings", get(get_settings).post(post_settings))
        .route("/api/recording", axum::routing::post(post_recording))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(from_fn_with_state(Arc::clone(&app), guard))
        .with_state(app)
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

/// A JSON answer.
fn json_response(status: StatusCode, v: &Value) -> Response {
    (
        status,
        [(header::CONTENT_TYPE, "application/json")],
        v.to_string(),
    )
        .into_response()
}

/// An error answer: `{"error": …}` and whatever else `extra` says.
fn error(status: StatusCode, message: &str, extra: Value) -> Response {
    let mut v = json!({ "error": message });
    if let (Some(o), Value::Object(e)) = (v.as_object_mut(), extra) {
        o.extend(e);
    }
    json_response(status, &v)
}

fn header_str<'a>(h: &'a HeaderMap, name: &str) -> Option<&'a str> {
    h.get(name).and_then(|v| v.to_str().ok())
}

/// The checks of [`Guard`] before any handler, and the headers every answer carries.
async fn guard(State(app): State<Arc<App>>, req: HttpRequest, next: Next) -> Response {
    let h = req.headers();
    let host = header_str(h, "host");
    let checked = app.guard.check_host(host).and_then(|()| {
        if matches!(*req.method(), Method::GET | Method::HEAD) {
            Ok(())
        } else {
            app.guard.check_write(
                host.unwrap_or(""),
                header_str(h, "origin"),
                header_str(h, "sec-fetch-site"),
                header_str(h, "content-type"),
                header_str(h, "x-echolock-token"),
            )
        }
    });
    let mut response = match checked {
        Ok(()) => next.run(req).await,
        Err(r) => error(
            StatusCode::from_u16(r.status).unwrap_or(StatusCode::FORBIDDEN),
            &r.reason,
            json!({}),
        ),
    };
    let hs = response.headers_mut();
    for (k, v) in [
        (
            "content-security-policy",
            "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
        ),
        ("x-content-type-options", "nosniff"),
        ("x-frame-options", "DENY"),
        ("referrer-policy", "no-referrer"),
        ("cache-control", "no-store"),
    ] {
        hs.insert(k, HeaderValue::from_static(v));
    }
    response
}

async fn status(State(app): State<Arc<App>>) -> Response {
    let v = app.shared.lock().status_json();
    json_response(StatusCode::OK, &v)
}

fn bins_json(app: &App, from: u64) -> (Vec<Value>, u64) {
    let s = app.shared.lock();
    (
        s.history.since(from).map(|b| b.json()).collect(),
        s.history.end(),
    )
}

async fn history(State(app): State<Arc<App>>) -> Response {
    let (bins, end) = bins_json(&app, 0);
    json_response(
        StatusCode::OK,
        &json!({"columns": ["t_s", "polarisation", "phase_rad", "amplitude_a", "state"],
            "state_words": ["acquiring", "locked", "holding"],
            "bins": bins, "end": end}),
    )
}

/// Ten events a second: `{"full": true|false, "status": …, "bins": […]}`; the first one
/// carries the whole history (a page that reopens gets the recent past), the others the
/// bins closed since. Each stream reads the shared state at its own pace and keeps
/// nothing per frame, so a slow browser holds up nobody.
async fn events(
    State(app): State<Arc<App>>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    let mut interval = tokio::time::interval(EVENT_EVERY);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let stream = futures_util::stream::unfold(
        (app, None::<u64>, interval),
        |(app, from, mut interval)| async move {
            interval.tick().await;
            if app.stop.load(Ordering::SeqCst) {
                return None;
            }
            let (bins, end) = bins_json(&app, from.unwrap_or(0));
            let status = app.shared.lock().status_json();
            let v = json!({"full": from.is_none(), "status": status, "bins": bins});
            let event = Event::default().data(v.to_string());
            Some((Ok(event), (app, Some(end), interval)))
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn keys() -> Response {
    let v: Vec<Value> = echolock_board::keys()
        .map(|k| {
            json!({"key": k.name, "unit": k.unit, "takes": k.takes, "allowed": k.allowed,
                "doc": k.doc.trim(), "restarts": k.restarts})
        })
        .collect();
    json_response(StatusCode::OK, &Value::Array(v))
}

/// Send `command` to the board through the link thread and wait for its outcome.
async fn ask(app: &App, command: Command) -> Result<Outcome, Response> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    app.requests
        .send(Request::Board(Box::new(command), tx))
        .map_err(|_| link_stopped())?;
    match rx.await {
        Ok(Ok(o)) => Ok(o),
        Ok(Err(e)) => Err(error(StatusCode::SERVICE_UNAVAILABLE, &e, json!({}))),
        Err(_) => Err(link_stopped()),
    }
}

/// The board answered with something else than what was asked.
fn unexpected(o: &Outcome) -> Response {
    error(
        StatusCode::BAD_GATEWAY,
        &format!(
            "unexpected answer from the board: {}",
            crate::link::outcome_json(o)
        ),
        json!({}),
    )
}

/// The link thread is gone (the monitor is stopping).
fn link_stopped() -> Response {
    error(
        StatusCode::SERVICE_UNAVAILABLE,
        "the link to the board has stopped",
        json!({}),
    )
}

async fn get_settings(State(app): State<Arc<App>>) -> Response {
    match ask(&app, Command::GetSettings).await {
        Ok(Outcome::Settings(s)) => json_response(StatusCode::OK, &settings_json(&s)),
        Ok(other) => unexpected(&other),
        Err(r) => r,
    }
}

/// A JSON value as the text a setting takes (`0.1`, `true`, `lowpass`).
fn value_text(key: &str, v: &Value) -> Result<String, String> {
    match v {
        Value::Number(n) => Ok(n.to_string()),
        Value::Bool(b) => Ok(b.to_string()),
        Value::String(s) => Ok(s.clone()),
        other => Err(format!(
            "`{key}` = {}: must be a number, true/false or a word",
            crate::format::truncated(&other.to_string())
        )),
    }
}

/// `POST /api/settings`: `{"key": value, …}`. Every key and value is checked here (the
/// board's keys and types, as `board set` checks them) and then by the board (ranges and
/// the rules between settings), which applies all of them or none; a refusal names the
/// key, the value and what is allowed, and nothing is changed.
async fn post_settings(State(app): State<Arc<App>>, body: Bytes) -> Response {
    let refuse = |status: StatusCode, message: String, key: Option<&str>, by: &str| {
        error(status, &message, json!({"key": key, "refused_by": by}))
    };
    let v: Value = match serde_json::from_slice(&body) {
        Ok(v) => v,
        Err(e) => {
            return refuse(
                StatusCode::BAD_REQUEST,
                format!(
                    "the body is not JSON: {e}; send an object of settings, e.g. {{\"sawtooth_frequency_hz\": 5}}"
                ),
                None,
                "monitor",
            );
        }
    };
    let Value::Object(changes) = v else {
        return refuse(
            StatusCode::BAD_REQUEST,
            "the body must be a JSON object of settings, e.g. {\"sawtooth_frequency_hz\": 5}"
                .into(),
            None,
            "monitor",
        );
    };
    if changes.is_empty() {
        return refuse(
            StatusCode::UNPROCESSABLE_ENTITY,
            "no setting given".into(),
            None,
            "monitor",
        );
    }
    let mut bad_key: Option<String> = None;
    let parsed = one_command(changes.iter().map(|(k, v)| {
        let change = value_text(k, v)
            .map_err(crate::error::CliError::input)
            .and_then(|text| parse_setting(k, &text));
        if change.is_err() && bad_key.is_none() {
            bad_key = Some(k.clone());
        }
        change
    }));
    let changes = match parsed {
        Ok(c) => c,
        Err(e) => {
            return refuse(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("{e}; nothing was changed"),
                bad_key.as_deref(),
                "monitor",
            );
        }
    };
    match ask(&app, Command::Set(changes)).await {
        Ok(Outcome::Applied {
            settings,
            restarted,
            stored,
        }) => json_response(
            StatusCode::OK,
            &json!({"outcome": "applied", "restarted": restarted, "stored": stored,
                "settings": settings_json(&settings)}),
        ),
        Ok(Outcome::Refused(r)) => error(
            StatusCode::UNPROCESSABLE_ENTITY,
            &refusal_message(&r),
            json!({"key": r.key.as_str(), "reason": r.reason.as_str(), "limit": r.limit,
                "refused_by": "board"}),
        ),
        Ok(other) => unexpected(&other),
        Err(r) => r,
    }
}

/// `POST /api/recording`: `{"recording": true}` or `false`.
async fn post_recording(State(app): State<Arc<App>>, body: Bytes) -> Response {
    let on = match serde_json::from_slice::<Value>(&body)
        .ok()
        .and_then(|v| v.get("recording").and_then(Value::as_bool))
    {
        Some(on) => on,
        None => {
            return error(
                StatusCode::BAD_REQUEST,
                "the body must be {\"recording\": true} or {\"recording\": false}",
                json!({}),
            );
        }
    };
    let (tx, rx) = tokio::sync::oneshot::channel();
    if app.requests.send(Request::Record(on, tx)).is_err() {
        return link_stopped();
    }
    match rx.await {
        Ok(Ok(file)) => json_response(
            StatusCode::OK,
            &json!({"recording": file.is_some(), "recording_file": file}),
        ),
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, &e, json!({})),
        Err(_) => link_stopped(),
    }
}
