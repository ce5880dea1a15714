//! The network side of `octotwin fleet`: the Zenoh subscriptions and queries that feed a
//! [`FleetState`], and the HTTP server of the page and its JSON. Zenoh's callbacks only lock
//! the table and apply one event; the viewers' `info` queries run on a thread of their own.

use std::io::Cursor;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use tiny_http::{Header, Method, Request, Response, Server};
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::{Feed, FleetArgs, FleetState, Token};
use octotwin_core::{Component, Keys};

/// The page: HTML with its script and style inline.
const PAGE: &str = include_str!("page.html");
/// How long a viewer's `info` query waits for its answer.
const INFO_TIMEOUT: Duration = Duration::from_secs(1);
/// How often the asking thread looks for viewers due.
const ASK_TICK: Duration = Duration::from_millis(250);

type Shared = Arc<Mutex<FleetState>>;

/// The table, whether or not a holder of the lock panicked (each event leaves it whole).
fn lock(state: &Mutex<FleetState>) -> MutexGuard<'_, FleetState> {
    state.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs the fleet until the process is stopped.
pub fn run(args: &FleetArgs) -> anyhow::Result<()> {
    let state: Shared = Arc::new(Mutex::new(FleetState::new(Instant::now())));
    let server =
        Server::http(args.http).map_err(|e| anyhow!("HTTP server on {}: {e}", args.http))?;
    let session = args.zenoh.open(Component::Launcher)?;
    let _subscribers = subscribe(&session, &state)?;
    let (asker, shared) = (session.clone(), state.clone());
    std::thread::Builder::new()
        .name("fleet-viewers".into())
        .spawn(move || ask_viewers(&asker, &shared))?;
    let addr = server.server_addr().to_ip().unwrap_or(args.http);
    println!("fleet page on http://{addr}/ (JSON: http://{addr}/fleet.json)");
    for request in server.incoming_requests() {
        answer(request, &state);
    }
    Ok(())
}

/// Declares the liveliness subscriber (with history) and the feeds' subscribers, and sends
/// the start-up liveliness query.
fn subscribe(session: &Session, state: &Shared) -> anyhow::Result<Vec<Subscriber<()>>> {
    let alive = Keys::every_cell().alive_all();
    let shared = state.clone();
    let tokens = session
        .liveliness()
        .declare_subscriber(&alive)
        .history(true)
        .callback(move |sample| {
            let token = match sample.kind() {
                SampleKind::Put => Token::Appeared,
                SampleKind::Delete => Token::Vanished,
            };
            lock(&shared).liveliness(sample.key_expr().as_str(), token, Instant::now());
        })
        .wait()
        .map_err(|e| anyhow!("liveliness subscriber on {alive}: {e}"))?;
    let mut subscribers = vec![tokens];
    for feed in Feed::ALL {
        let (expr, shared) = (feed.key_expr(), state.clone());
        let subscriber = session
            .declare_subscriber(&expr)
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                lock(&shared).apply(feed, sample.key_expr().as_str(), &payload);
            })
            .wait()
            .map_err(|e| anyhow!("subscriber on {expr}: {e}"))?;
        subscribers.push(subscriber);
    }
    let shared = state.clone();
    session
        .liveliness()
        .get(&alive)
        .timeout(Duration::from_secs(2))
        .callback(move |reply| match reply.result() {
            Ok(sample) => {
                let key = sample.key_expr().as_str();
                lock(&shared).liveliness(key, Token::Listed, Instant::now());
            }
            Err(e) => tracing::debug!("liveliness query answered with an error: {e:?}"),
        })
        .wait()
        .map_err(|e| anyhow!("liveliness query on {alive}: {e}"))?;
    Ok(subscribers)
}

/// Asks every viewer that is due for its web page address, forever.
fn ask_viewers(session: &Session, state: &Mutex<FleetState>) {
    loop {
        let due = lock(state).viewers_due(Instant::now());
        for cell in due {
            let answer = viewer_info(session, &cell);
            lock(state).viewer_info(&cell, answer.as_deref());
        }
        std::thread::sleep(ASK_TICK);
    }
}

/// The payload of the first answer of cell `cell`'s viewer to an `info` query, if any.
fn viewer_info(session: &Session, cell: &str) -> Option<Vec<u8>> {
    let key = Keys::new(cell).ok()?.info(Component::Viewer);
    let replies = session.get(&key).timeout(INFO_TIMEOUT).wait();
    let reply = replies
        .map_err(|e| tracing::debug!("querying {key}: {e}"))
        .ok()?
        .recv()
        .ok()?;
    match reply.result() {
        Ok(sample) => Some(sample.payload().to_bytes().into_owned()),
        Err(e) => {
            tracing::debug!("{key} answered with an error: {e:?}");
            None
        }
    }
}

/// Answers one HTTP request: the page, the JSON, or an error status.
fn answer(request: Request, state: &Mutex<FleetState>) {
    let path = request.url().split('?').next().unwrap_or_default();
    let response = match (request.method(), path) {
        (Method::Get | Method::Head, "/" | "/index.html") => {
            typed(PAGE.as_bytes().to_vec(), "text/html; charset=utf-8")
        }
        (Method::Get | Method::Head, "/fleet.json") => {
            let fleet = lock(state).snapshot(Instant::now());
            match serde_json::to_vec(&fleet) {
                Ok(json) => typed(json, "application/json"),
                Err(e) => typed(format!("{e}\n").into_bytes(), "text/plain").with_status_code(500),
            }
        }
        (Method::Get | Method::Head, _) => {
            typed(b"not found\n".to_vec(), "text/plain").with_status_code(404)
        }
        _ => typed(b"only GET and HEAD\n".to_vec(), "text/plain").with_status_code(405),
    };
    if let Err(e) = request.respond(response) {
        tracing::debug!("HTTP answer not sent: {e}");
    }
}

/// A response of `body` with its content type, never cached, scripts only from the page.
fn typed(body: Vec<u8>, content_type: &str) -> Response<Cursor<Vec<u8>>> {
    let headers = [
        ("Content-Type", content_type),
        ("Cache-Control", "no-store"),
        ("X-Content-Type-Options", "nosniff"),
        (
            "Content-Security-Policy",
            "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; \
             connect-src 'self'; frame-ancestors 'none'",
        ),
    ];
    let mut response = Response::from_data(body);
    for (name, value) in headers {
        if let Ok(header) = Header::from_bytes(name, value) {
            response.add_header(header);
        }
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_is_self_contained() {
        for external in ["src=", "href=\"http", "@import", "url("] {
            assert!(!PAGE.contains(external), "the page loads {external}");
        }
        assert!(PAGE.contains("fleet.json"));
        assert!(!PAGE.contains("innerHTML"), "data must go in as text");
    }
}
