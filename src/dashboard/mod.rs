//! `physsplat dashboard`: a web page and a JSON API over a queue folder, served by physsplat
//! itself (axum on tokio; the page's HTML, CSS and script are built into the binary, so nothing
//! needs a network or a build step). It reads the queue through the `farm` module's own types and
//! acts only through `farm`'s functions (cancel, retry, priority, submit), so it follows the
//! scheduler's locking rules and works while workers run, on one machine or a shared folder.
//!
//! Safety: it listens on loopback unless given a token (`--token-file`), which every request then
//! needs (`Authorization: Bearer`, or the cookie that opening `/?token=…` sets); on loopback a
//! request must name a loopback host (no DNS rebinding). Actions are POSTs carrying the page's
//! CSRF header, and refused from another site's page. Files are served only from the output
//! folders of the queue's jobs, never through a link (`files`); bodies over [`MAX_BODY`] are
//! refused; a record that cannot be read is an error row, never an error of the server.

pub mod files;
pub mod guard;
pub mod submit;
pub mod views;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Path as UrlPath, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::json;

use crate::farm::{self, CancelOutcome, FarmError, PriorityOutcome, Queue, RetryOutcome};
use guard::{Policy, RequestFacts, Verdict};

/// The largest request body taken (a job spec is a few kilobytes).
pub const MAX_BODY: usize = 1 << 20;

const INDEX_HTML: &str = include_str!("../../assets/dashboard/index.html");
const APP_JS: &str = include_str!("../../assets/dashboard/app.js");
const STYLE_CSS: &str = include_str!("../../assets/dashboard/style.css");

/// How the dashboard is started.
#[derive(Debug, Clone)]
pub struct DashboardOptions {
    pub queue: PathBuf,
    pub listen: SocketAddr,
    /// The secret every request needs; required when `listen` is not a loopback address.
    pub token: Option<String>,
    /// Relative paths in specs submitted through the page are relative to this folder.
    pub specs_root: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum DashboardError {
    #[error(
        "listening on {0} would open the queue to the network: give --token-file FILE (a secret \
         of 16 or more characters that every request must then carry), or listen on 127.0.0.1"
    )]
    NeedsToken(SocketAddr),
    #[error("the token in `{}` is {len} characters long; use 16 or more", path.display())]
    ShortToken { path: PathBuf, len: usize },
    #[error("`{}`: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("cannot listen on {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("{0}")]
    Farm(#[from] FarmError),
    #[error("the dashboard stopped: {0}")]
    Server(std::io::Error),
}

/// Reads a token file: its first line, trimmed.
pub fn read_token(path: &Path) -> Result<String, DashboardError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| DashboardError::Io { path: path.to_path_buf(), source })?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    if token.len() < 16 {
        return Err(DashboardError::ShortToken { path: path.to_path_buf(), len: token.len() });
    }
    Ok(token)
}

#[derive(Clone)]
struct App {
    queue: Queue,
    specs_root: PathBuf,
    policy: Arc<Policy>,
    index: Arc<String>,
    stats: Arc<views::StatsCache>,
}

/// A bound dashboard, ready to serve.
pub struct Dashboard {
    listener: tokio::net::TcpListener,
    router: Router,
    addr: SocketAddr,
}

impl Dashboard {
    /// Binds the address (port 0 picks a free one) and builds the routes.
    pub async fn bind(opts: DashboardOptions) -> Result<Self, DashboardError> {
        if !opts.listen.ip().is_loopback() && opts.token.is_none() {
            return Err(DashboardError::NeedsToken(opts.listen));
        }
        let queue = Queue::create(&opts.queue)?;
        let listener = tokio::net::TcpListener::bind(opts.listen)
            .await
            .map_err(|source| DashboardError::Bind { addr: opts.listen, source })?;
        let addr = listener
            .local_addr()
            .map_err(|source| DashboardError::Bind { addr: opts.listen, source })?;
        let csrf = guard::random_token()
            .map_err(|source| DashboardError::Io { path: "/dev/urandom".into(), source })?;
        let mut hosts = vec!["127.0.0.1".to_string(), "localhost".to_string(), "[::1]".to_string()];
        hosts.push(match addr.ip() {
            std::net::IpAddr::V6(ip) => format!("[{ip}]"),
            ip => ip.to_string(),
        });
        let policy = Arc::new(Policy { token: opts.token.clone(), csrf: csrf.clone(), hosts });
        let index = Arc::new(INDEX_HTML.replace("{{CSRF}}", &csrf));
        let specs_root = std::path::absolute(&opts.specs_root)
            .map_err(|source| DashboardError::Io { path: opts.specs_root.clone(), source })?;
        let stats = Arc::default();
        let app = App { queue, specs_root, policy, index, stats };
        Ok(Self { listener, router: router(app), addr })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Serves until `shutdown` completes.
    pub async fn serve(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> Result<(), DashboardError> {
        axum::serve(self.listener, self.router)
            .with_graceful_shutdown(shutdown)
            .await
            .map_err(DashboardError::Server)
    }
}

fn router(app: App) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/app.js", get(|| async { asset(APP_JS, "text/javascript; charset=utf-8") }))
        .route("/style.css", get(|| async { asset(STYLE_CSS, "text/css; charset=utf-8") }))
        .route("/api", get(api_index))
        .route("/api/queue", get(queue_api))
        .route("/api/jobs/{id}", get(job_api))
        .route("/api/jobs/{id}/stats", get(stats_api))
        .route("/api/jobs/{id}/thumbnail", get(thumbnail_api))
        .route("/api/jobs/{id}/files/{*path}", get(file_api))
        .route("/api/workers", get(workers_api))
        .route("/api/notifications", get(notifications_api))
        .route("/api/jobs/{id}/cancel", post(cancel_api))
        .route("/api/jobs/{id}/retry", post(retry_api))
        .route("/api/jobs/{id}/priority", post(priority_api))
        .route("/api/submit", post(submit_api))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such page") })
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(middleware::from_fn_with_state(app.clone(), guard_layer))
        .with_state(app)
}

/// Every endpoint, for `GET /api` (the README documents each).
const ENDPOINTS: &[(&str, &str)] = &[
    ("GET /api/queue", "every job: state, stage, progress, rate, ETA; unreadable records"),
    ("GET /api/jobs/{id}", "a job: its row, record, resolved spec, runs with log tails, files"),
    ("GET /api/jobs/{id}/stats", "per-frame substeps, max speed, clamped particles; rates"),
    ("GET /api/jobs/{id}/thumbnail", "the newest rendered frame (PNG)"),
    ("GET /api/jobs/{id}/files/{path}", "a file of the job's output folder (ranges served)"),
    ("GET /api/workers", "every worker seen: host, slots, GPUs, stages, heartbeat; dead ones"),
    ("GET /api/notifications", "the newest --on-done/--on-fail commands, with their output"),
    ("POST /api/jobs/{id}/cancel", "cancel a job"),
    ("POST /api/jobs/{id}/retry", "queue a failed or cancelled job again"),
    ("POST /api/jobs/{id}/priority", "{\"priority\": N}: change a queued job's priority"),
    (
        "POST /api/submit",
        "{\"toml\", \"file_name\", \"set\", \"preview\", \"priority\"}: queue a spec",
    ),
];

async fn api_index() -> Response {
    let list: Vec<_> =
        ENDPOINTS.iter().map(|(e, what)| json!({ "endpoint": e, "what": what })).collect();
    axum::Json(json!({ "endpoints": list })).into_response()
}

async fn guard_layer(State(app): State<App>, req: Request, next: Next) -> Response {
    let headers = req.headers();
    let text = |name: header::HeaderName| headers.get(name).and_then(|v| v.to_str().ok());
    let query_token =
        req.uri().query().and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("token=")));
    let facts = RequestFacts {
        method_is_post: req.method() == Method::POST,
        host: text(header::HOST),
        origin: text(header::ORIGIN),
        authorization: text(header::AUTHORIZATION),
        cookie: text(header::COOKIE),
        csrf: headers.get(guard::CSRF_HEADER).and_then(|v| v.to_str().ok()),
        query_token,
    };
    let too_long = text(header::CONTENT_LENGTH)
        .and_then(|l| l.parse::<u64>().ok())
        .is_some_and(|l| l > MAX_BODY as u64);
    let mut response = match app.policy.judge(&facts) {
        Verdict::Allow if too_long => ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("the request body is over {MAX_BODY} bytes"),
        )
        .into_response(),
        Verdict::Allow => next.run(req).await,
        Verdict::SetCookieAndRedirect => {
            let token = app.policy.token.as_deref().unwrap_or("");
            let cookie =
                format!("{}={token}; HttpOnly; SameSite=Strict; Path=/", guard::TOKEN_COOKIE);
            let mut r = StatusCode::SEE_OTHER.into_response();
            let h = r.headers_mut();
            h.insert(header::LOCATION, HeaderValue::from_static("/"));
            if let Ok(v) = HeaderValue::from_str(&cookie) {
                h.insert(header::SET_COOKIE, v);
            }
            r
        }
        Verdict::Unauthorised => {
            let mut r = ApiError::new(
                StatusCode::UNAUTHORIZED,
                "not authorised: send `Authorization: Bearer TOKEN`, or open /?token=TOKEN once",
            )
            .into_response();
            r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            r
        }
        Verdict::Forbidden(why) => ApiError::new(StatusCode::FORBIDDEN, why).into_response(),
    };
    for (k, v) in guard::SECURITY_HEADERS {
        response.headers_mut().insert(*k, HeaderValue::from_static(v));
    }
    response
}

/// An error as the API answers it: `{"error": "..."}` with a status.
struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self { status, message: message.into() }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, axum::Json(json!({ "error": self.message }))).into_response()
    }
}

impl From<FarmError> for ApiError {
    fn from(e: FarmError) -> Self {
        let status = match e {
            FarmError::UnknownJob { .. } => StatusCode::NOT_FOUND,
            FarmError::AmbiguousJob { .. } => StatusCode::BAD_REQUEST,
            FarmError::Spec(_) | FarmError::FolderOfAnotherSpec { .. } => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        Self::new(status, e.to_string())
    }
}

type ApiResult = Result<Response, ApiError>;

/// Runs file-system work off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

fn asset(body: &'static str, content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

async fn index(State(app): State<App>) -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], app.index.to_string()).into_response()
}

fn now() -> u64 {
    farm::time::now_ms()
}

async fn queue_api(State(app): State<App>) -> ApiResult {
    let view = blocking(move || Ok(views::queue_view(&app.queue, now())?)).await?;
    Ok(axum::Json(view).into_response())
}

async fn workers_api(State(app): State<App>) -> ApiResult {
    let view = blocking(move || Ok(views::workers_view(&app.queue, now())?)).await?;
    Ok(axum::Json(view).into_response())
}

/// Notifications a page lists at most.
const NOTIFICATIONS: usize = 200;

async fn notifications_api(State(app): State<App>) -> ApiResult {
    let view = blocking(move || Ok(views::notifications_view(&app.queue, NOTIFICATIONS)?)).await?;
    Ok(axum::Json(view).into_response())
}

async fn job_api(State(app): State<App>, UrlPath(id): UrlPath<String>) -> ApiResult {
    let view = blocking(move || {
        let id = app.queue.resolve(&id)?;
        Ok(views::job_view(&app.queue, &id, now())?)
    })
    .await?;
    Ok(axum::Json(view).into_response())
}

/// The record of job `id` (or a unique prefix of it).
fn record(queue: &Queue, id: &str) -> Result<farm::JobRecord, ApiError> {
    Ok(queue.read_job(&queue.resolve(id)?)?)
}

async fn stats_api(State(app): State<App>, UrlPath(id): UrlPath<String>) -> ApiResult {
    let view =
        blocking(move || Ok(views::stats_view(&record(&app.queue, &id)?.job_dir, &app.stats)))
            .await?;
    Ok(axum::Json(view).into_response())
}

async fn thumbnail_api(State(app): State<App>, UrlPath(id): UrlPath<String>) -> ApiResult {
    let bytes = blocking(move || {
        let job = record(&app.queue, &id)?;
        let missing = || ApiError::new(StatusCode::NOT_FOUND, "no frame rendered yet");
        let k = views::newest_frame(&job.job_dir.join("frames"), job.frames).ok_or_else(missing)?;
        let rel = format!("frames/{k:05}.png");
        let path = files::resolve(&job.job_dir, &rel).map_err(refused)?;
        std::fs::read(path).map_err(|_| missing())
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], bytes).into_response())
}

fn refused(e: files::Refused) -> ApiError {
    let status = match e {
        files::Refused::Missing(_) => StatusCode::NOT_FOUND,
        _ => StatusCode::FORBIDDEN,
    };
    ApiError::new(status, e.to_string())
}

async fn file_api(
    State(app): State<App>,
    UrlPath((id, rel)): UrlPath<(String, String)>,
    headers: HeaderMap,
) -> ApiResult {
    let range = headers.get(header::RANGE).and_then(|v| v.to_str().ok()).map(str::to_string);
    blocking(move || {
        let job = record(&app.queue, &id)?;
        let path = files::resolve(&job.job_dir, &rel).map_err(refused)?;
        let io =
            |e: std::io::Error| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
        let len = std::fs::metadata(&path).map_err(io)?.len();
        let kind = files::content_type(&path);
        match files::parse_range(range.as_deref(), len) {
            Err(files::Unsatisfiable) => {
                let mut r =
                    ApiError::new(StatusCode::RANGE_NOT_SATISFIABLE, "range not satisfiable")
                        .into_response();
                if let Ok(v) = HeaderValue::from_str(&format!("bytes */{len}")) {
                    r.headers_mut().insert(header::CONTENT_RANGE, v);
                }
                Ok(r)
            }
            Ok(None) => {
                let bytes = std::fs::read(&path).map_err(io)?;
                Ok((
                    [(header::CONTENT_TYPE, kind), (header::ACCEPT_RANGES, "bytes")],
                    Body::from(bytes),
                )
                    .into_response())
            }
            Ok(Some(want)) => {
                let (bytes, got) = files::read_range(&path, want).map_err(io)?;
                let content_range = format!("bytes {}-{}/{len}", got.start, got.end);
                let mut r = (StatusCode::PARTIAL_CONTENT, Body::from(bytes)).into_response();
                let h = r.headers_mut();
                h.insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
                h.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
                if let Ok(v) = HeaderValue::from_str(&content_range) {
                    h.insert(header::CONTENT_RANGE, v);
                }
                Ok(r)
            }
        }
    })
    .await
}

async fn cancel_api(State(app): State<App>, UrlPath(id): UrlPath<String>) -> ApiResult {
    let body = blocking(move || {
        let (id, outcome) = farm::cancel(&app.queue, &id, now())?;
        let (word, message) = match outcome {
            CancelOutcome::Cancelled => ("cancelled", format!("{id} cancelled")),
            CancelOutcome::Requested { stage } => (
                "requested",
                format!(
                    "{id}: cancel requested; its worker stops the {} stage at its next lease \
                     renewal",
                    stage.map_or("running".to_string(), |s| s.to_string())
                ),
            ),
            CancelOutcome::AlreadyFinished(state) => {
                ("already_finished", format!("{id} had already finished: {state}"))
            }
        };
        Ok(json!({ "id": id, "outcome": word, "message": message }))
    })
    .await?;
    Ok(axum::Json(body).into_response())
}

async fn retry_api(State(app): State<App>, UrlPath(id): UrlPath<String>) -> ApiResult {
    let body = blocking(move || {
        let (id, outcome) = farm::retry(&app.queue, &id, now())?;
        match outcome {
            RetryOutcome::Queued(stage) => Ok(json!({
                "id": id,
                "state": "queued",
                "message": format!(
                    "{id} queued again at its {} stage",
                    stage.map_or("first".to_string(), |s| s.to_string())
                ),
            })),
            RetryOutcome::NotRetryable(state) => Err(ApiError::new(
                StatusCode::CONFLICT,
                format!("{id} is {state}: only failed and cancelled jobs are retried"),
            )),
        }
    })
    .await?;
    Ok(axum::Json(body).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PriorityRequest {
    priority: i32,
}

async fn priority_api(
    State(app): State<App>,
    UrlPath(id): UrlPath<String>,
    body: Result<axum::Json<PriorityRequest>, axum::extract::rejection::JsonRejection>,
) -> ApiResult {
    let axum::Json(req) = body.map_err(rejection)?;
    let body = blocking(move || {
        let (id, outcome) = farm::set_priority(&app.queue, &id, req.priority, now())?;
        match outcome {
            PriorityOutcome::Changed { from, to } => Ok(json!({
                "id": id,
                "priority": to,
                "message": format!("{id}: priority {from} → {to}"),
            })),
            PriorityOutcome::NotQueued(state) => Err(ApiError::new(
                StatusCode::CONFLICT,
                format!("{id} is {state}: only a queued job's priority changes"),
            )),
        }
    })
    .await?;
    Ok(axum::Json(body).into_response())
}

fn rejection(e: axum::extract::rejection::JsonRejection) -> ApiError {
    ApiError::new(e.status(), e.body_text())
}

async fn submit_api(
    State(app): State<App>,
    body: Result<axum::Json<submit::SubmitRequest>, axum::extract::rejection::JsonRejection>,
) -> ApiResult {
    let axum::Json(req) = body.map_err(rejection)?;
    let result =
        blocking(move || Ok(submit::submit(&app.queue, &app.specs_root, &req, now()))).await?;
    Ok(match result {
        Ok(r) => axum::Json(r).into_response(),
        Err(e) => (StatusCode::UNPROCESSABLE_ENTITY, axum::Json(e)).into_response(),
    })
}
