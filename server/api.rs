//! The REST API: routes, handlers, bearer tokens, and the OpenAPI document
//! generated from the handlers' annotations.

use std::sync::Arc;
use std::time::Instant;

use axum::body::Body;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{
    DefaultBodyLimit, FromRequest as _, MatchedPath, Multipart, Path, Query, Request, State,
};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};
use sha2::{Digest as _, Sha256};
use swarmtopo_pipeline::tracks::{csv_field, spreadsheet_safe};
use swarmtopo_pipeline::{Topology, Truth};
use tokio::sync::{Notify, watch};
use tower_http::timeout::TimeoutBody;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{IntoParams, OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::clock::parse_rfc3339;
use crate::error::{ApiError, Problem};
use crate::metrics::Metrics;
use crate::model::{Job, JobState, Page, Recording};
use crate::store::{Deleted, JobFilter, NewJob, Stats, Store, StoredTurn, Submitted, hex};
use crate::upload::{Format, TempUpload, drain_body, save_stream, store_upload};
use crate::worker::params_from_json;

/// Largest JSON body accepted (a job submission with its truth.json).
pub const MAX_JSON_BYTES: usize = 16 << 20;

/// What a client is told to wait before retrying a submission to a full queue, seconds.
const RETRY_AFTER_S: u64 = 5;

/// Largest page of a listing.
const MAX_PAGE_SIZE: i64 = 1000;

/// The limits and tokens the API enforces.
#[derive(Debug, Clone)]
pub struct ApiSettings {
    /// Largest upload, bytes.
    pub max_upload_bytes: u64,
    /// Most jobs waiting in the queue; submissions past it get 429.
    pub max_queued: i64,
    /// Starts a job gets before it fails for good.
    pub max_attempts: i64,
    /// Workers of this process (for `/metrics`).
    pub workers: usize,
    /// Token for uploads, jobs, cancel and delete.
    pub write_token: Option<String>,
    /// Token for queries (the write token is accepted too).
    pub read_token: Option<String>,
    /// Memory budget of one analysis, bytes (LiveAnalyze windows).
    pub memory_budget_bytes: u64,
    /// Longest one LiveAnalyze update may run (none: no limit).
    pub job_timeout: Option<std::time::Duration>,
    /// Longest a REST request's body may go without sending data.
    pub body_timeout: std::time::Duration,
    /// Most pixels a stereo clip's frames may have.
    pub max_frame_pixels: u64,
}

/// What every handler sees.
#[derive(Debug, Clone)]
pub struct AppState {
    pub(crate) store: Store,
    pub(crate) settings: Arc<ApiSettings>,
    wake: Arc<Notify>,
    metrics: Arc<Metrics>,
    pub(crate) shutdown: watch::Receiver<bool>,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "swarmtopo",
        description = "Infers the communication topology of a drone swarm from its 3D tracks: \
            upload a recording, submit a job, read the report."
    ),
    components(schemas(Problem, JobState)),
    modifiers(&BearerAuth),
    tags(
        (name = "recordings", description = "Uploaded track files and stereo clips"),
        (name = "jobs", description = "Analyses and their results"),
        (name = "service", description = "Health, readiness, metrics")
    )
)]
struct ApiDoc;

struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        if let Some(c) = openapi.components.as_mut() {
            c.add_security_scheme(
                "bearer",
                SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
            );
        }
    }
}

impl AppState {
    /// The state of every handler, REST and gRPC.
    pub fn new(
        store: Store,
        settings: ApiSettings,
        wake: Arc<Notify>,
        metrics: Arc<Metrics>,
        shutdown: watch::Receiver<bool>,
    ) -> AppState {
        AppState {
            store,
            settings: Arc::new(settings),
            wake,
            metrics,
            shutdown,
        }
    }
}

/// The whole HTTP surface: the REST routes with their OpenAPI document at `/openapi.json`,
/// merged with `grpc` (routes that carry their own limits), then the problem+json fallbacks
/// and request counting over all of it.
pub fn router(state: AppState, grpc: Router) -> Router {
    let upload_limit = DefaultBodyLimit::max(state.settings.max_upload_bytes as usize + (1 << 20));
    let body_timeout = state.settings.body_timeout;
    let uploads = OpenApiRouter::new()
        .routes(routes!(upload_recording))
        .routes(routes!(submit_job))
        .layer(upload_limit);
    let writes = OpenApiRouter::new()
        .routes(routes!(delete_recording))
        .routes(routes!(delete_job))
        .routes(routes!(cancel_job))
        .layer(DefaultBodyLimit::max(MAX_JSON_BYTES))
        .merge(uploads)
        .route_layer(middleware::from_fn_with_state(state.clone(), require_write));
    let reads = OpenApiRouter::new()
        .routes(routes!(get_recording))
        .routes(routes!(list_jobs))
        .routes(routes!(get_job))
        .routes(routes!(get_report))
        .routes(routes!(get_turns))
        .routes(routes!(get_graph))
        .routes(routes!(get_tracks))
        .routes(routes!(get_stats))
        .routes(routes!(get_metrics))
        .layer(DefaultBodyLimit::max(MAX_JSON_BYTES))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_read));
    let open = OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz));
    let (rest, doc) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(writes)
        .merge(reads)
        .merge(open)
        .split_for_parts();
    let doc = Arc::new(doc);
    rest.route(
        "/openapi.json",
        axum::routing::get(move || {
            let doc = doc.clone();
            async move { Json(doc.as_ref().clone()) }
        }),
    )
    .route(
        "/",
        axum::routing::get(|| page(PAGE_HTML, "text/html; charset=utf-8")),
    )
    .route(
        "/app.js",
        axum::routing::get(|| page(PAGE_JS, "text/javascript; charset=utf-8")),
    )
    .route(
        "/app.css",
        axum::routing::get(|| page(PAGE_CSS, "text/css; charset=utf-8")),
    )
    .with_state(state.clone())
    // REST bodies come whole or not at all: a pause this long ends the request. (gRPC streams
    // may pause between messages, so the layer stops here.)
    .layer(middleware::map_request(
        move |request: Request| async move {
            request.map(|body| Body::new(TimeoutBody::new(body_timeout, body)))
        },
    ))
    .merge(grpc)
    // After the merge, so that an unknown path is a REST 404, not a gRPC status.
    .fallback(|| async { ApiError::NotFound("no such route".to_string()) })
    .method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed })
    .layer(middleware::from_fn_with_state(state, count_requests))
}

/// The dashboard, embedded in the binary (it asks for a token itself when the API needs one).
const PAGE_HTML: &str = include_str!("web/index.html");
const PAGE_JS: &str = include_str!("web/app.js");
const PAGE_CSS: &str = include_str!("web/app.css");

async fn page(body: &'static str, content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

async fn count_requests(State(app): State<AppState>, request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = request.method().to_string();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", MatchedPath::as_str)
        .to_string();
    let response = next.run(request).await;
    app.metrics.request(
        &method,
        &route,
        response.status().as_u16(),
        started.elapsed(),
    );
    response
}

/// SHA-256 of a token, so comparisons take the same time whatever the lengths.
fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// Whether the request's bearer token is one of `accepted`, compared in constant time.
fn bearer_matches(headers: &HeaderMap, accepted: &[&str]) -> bool {
    let value = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    token_accepted(value, accepted)
}

/// Whether an `Authorization` value (`Bearer <token>`) carries one of `accepted`, compared in
/// constant time.
pub(crate) fn token_accepted(value: Option<&str>, accepted: &[&str]) -> bool {
    let Some(given) = value.and_then(|v| {
        v.strip_prefix("Bearer ")
            .or_else(|| v.strip_prefix("bearer "))
    }) else {
        return false;
    };
    let given = digest(given.trim());
    let mut any = false;
    for token in accepted {
        let want = digest(token);
        let diff = given
            .iter()
            .zip(&want)
            .fold(0u8, |acc, (a, b)| acc | (a ^ b));
        any |= diff == 0;
    }
    any
}

async fn require_write(
    State(app): State<AppState>,
    request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if let Some(token) = &app.settings.write_token
        && !bearer_matches(request.headers(), &[token])
    {
        drain_body(request.into_body()).await;
        return Err(ApiError::Unauthorized("write"));
    }
    Ok(next.run(request).await)
}

async fn require_read(
    State(app): State<AppState>,
    request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if let Some(token) = &app.settings.read_token {
        let mut accepted = vec![token.as_str()];
        accepted.extend(app.settings.write_token.as_deref());
        if !bearer_matches(request.headers(), &accepted) {
            drain_body(request.into_body()).await;
            return Err(ApiError::Unauthorized("read"));
        }
    }
    Ok(next.run(request).await)
}

fn media_type(headers: &HeaderMap) -> String {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Refuses a body whose declared length is over the limit before reading any of it.
fn check_length(headers: &HeaderMap, limit: u64) -> Result<(), ApiError> {
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    match declared {
        Some(n) if n > limit => Err(ApiError::TooLarge(limit)),
        _ => Ok(()),
    }
}

/// The format a multipart part names by its Content-Type or, failing that, its file name.
fn part_format(
    content_type: Option<&str>,
    file_name: Option<&str>,
) -> Result<Option<Format>, ApiError> {
    if let Some(f) = content_type
        .map(Format::from_media_type)
        .transpose()?
        .flatten()
    {
        return Ok(Some(f));
    }
    let name = file_name.unwrap_or("").to_ascii_lowercase();
    Ok([
        (".csv", Format::Csv),
        (".ndjson", Format::Ndjson),
        (".jsonl", Format::Ndjson),
        (".zip", Format::Zip),
        (".tar", Format::Tar),
        (".tar.gz", Format::Gzip),
        (".tgz", Format::Gzip),
    ]
    .into_iter()
    .find(|(ext, _)| name.ends_with(ext))
    .map(|(_, f)| f))
}

fn multipart_error(e: axum::extract::multipart::MultipartError, limit: u64) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::TooLarge(limit)
    } else {
        match ApiError::body_broke(&e) {
            timeout @ ApiError::RequestTimeout(_) => timeout,
            _ => e.into(),
        }
    }
}

/// The parts of a multipart upload: the file (on disk), and for a one-shot job its params and
/// truth.
struct Form {
    file: Option<(TempUpload, Option<Format>)>,
    params: Option<String>,
    truth: Option<String>,
}

async fn read_form(app: &AppState, request: Request) -> Result<Form, ApiError> {
    let limit = app.settings.max_upload_bytes;
    let mut multipart = Multipart::from_request(request, app)
        .await
        .map_err(|e| ApiError::BadRequest(format!("multipart body: {}", e.body_text())))?;
    let mut form = Form {
        file: None,
        params: None,
        truth: None,
    };
    while let Some(field) = multipart
        .next_field()
        .await
        .map_err(|e| multipart_error(e, limit))?
    {
        let name = field.name().unwrap_or("").to_string();
        match name.as_str() {
            "file" => {
                if form.file.is_some() {
                    return Err(ApiError::BadRequest(
                        "multipart body: more than one file part".to_string(),
                    ));
                }
                let format = part_format(field.content_type(), field.file_name())?;
                let saved = save_stream(field, &app.store.tmp_dir(), limit).await?;
                form.file = Some((saved, format));
            }
            "params" | "truth" => {
                let slot = if name == "params" {
                    &mut form.params
                } else {
                    &mut form.truth
                };
                if slot.is_some() {
                    return Err(ApiError::BadRequest(format!(
                        "multipart body: more than one {name} part"
                    )));
                }
                // Read no more than a JSON part may hold, whatever the body's limit.
                let mut field = field;
                let mut bytes = Vec::new();
                while let Some(chunk) =
                    field.chunk().await.map_err(|e| multipart_error(e, limit))?
                {
                    if bytes.len() + chunk.len() > MAX_JSON_BYTES {
                        return Err(ApiError::TooLarge(MAX_JSON_BYTES as u64));
                    }
                    bytes.extend_from_slice(&chunk);
                }
                let text = String::from_utf8(bytes).map_err(|_| {
                    ApiError::BadRequest(format!("multipart body: the {name} part is not UTF-8"))
                })?;
                *slot = Some(text);
            }
            other => {
                return Err(ApiError::BadRequest(format!(
                    "multipart body: unknown part {other:?}; the parts are file, params and truth"
                )));
            }
        }
    }
    Ok(form)
}

fn created(recording: &Recording, new: bool) -> Response {
    let status = if new {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    let mut response = (status, Json(recording)).into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("/v1/recordings/{}", recording.id)) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    response
}

/// Upload a recording.
///
/// The raw body (Content-Type `text/csv`, `application/x-ndjson`, `application/zip`,
/// `application/x-tar`, `application/gzip`, or `application/octet-stream` to let the bytes
/// decide) or `multipart/form-data` with a `file` part. Track files are checked before they are
/// stored, stereo clips are read and their first pair decoded; the same bytes twice give the
/// same recording (200 instead of 201). A Content-Type that is none of these gets 415.
#[utoipa::path(post, path = "/v1/recordings", tag = "recordings",
    request_body(description = "The recording's bytes", content(
        (String = "text/csv"), (String = "application/x-ndjson"), (String = "multipart/form-data"))),
    responses(
        (status = 201, description = "Stored", body = Recording),
        (status = 200, description = "The same bytes were stored before", body = Recording),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 413, body = Problem, content_type = "application/problem+json"),
        (status = 415, body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Malformed track file (line and field named) or stereo clip (entry named)", body = Problem,
            content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn upload_recording(
    State(app): State<AppState>,
    request: Request,
) -> Result<Response, ApiError> {
    let limit = app.settings.max_upload_bytes;
    check_length(request.headers(), limit)?;
    let media = media_type(request.headers());
    let (upload, format) = if media.starts_with("multipart/form-data") {
        let form = read_form(&app, request).await?;
        if form.params.is_some() || form.truth.is_some() {
            return Err(ApiError::BadRequest(
                "multipart body: params and truth belong to POST /v1/jobs".to_string(),
            ));
        }
        form.file
            .ok_or_else(|| ApiError::BadRequest("multipart body: no file part".to_string()))?
    } else {
        let format = match Format::from_media_type(&media) {
            Ok(f) => f,
            Err(e) => {
                drain_body(request.into_body()).await;
                return Err(e);
            }
        };
        let upload = save_stream(
            request.into_body().into_data_stream(),
            &app.store.tmp_dir(),
            limit,
        )
        .await?;
        (upload, format)
    };
    let (recording, new) =
        store_upload(&app.store, upload, format, app.settings.max_frame_pixels).await?;
    Ok(created(&recording, new))
}

/// A job submission.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SubmitJob {
    /// The recording to analyse.
    pub recording_id: String,
    /// Analysis parameters, name to value (e.g. `{"tau": 0.6}`); see `swarmtopo analyze
    /// --param list`.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub params: Option<Value>,
    /// Ground truth (the content of a truth.json): the report then carries an evaluation.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub truth: Option<Value>,
}

/// Submit a job.
///
/// `application/json` naming a stored recording, or `multipart/form-data` with a `file` part
/// (stored as a recording first) and optional `params` (JSON object) and `truth` (truth.json)
/// parts. An `Idempotency-Key` header makes a retry return the first job; the same key with
/// another request is refused (422). A full queue answers 429 with Retry-After.
#[utoipa::path(post, path = "/v1/jobs", tag = "jobs",
    request_body(description = "What to analyse", content(
        (SubmitJob = "application/json"), (String = "multipart/form-data"))),
    params(("Idempotency-Key" = Option<String>, Header, description = "Makes a retried submit return the first job")),
    responses(
        (status = 202, description = "Queued (or the first job of this Idempotency-Key)", body = Job),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 413, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "The queue is full", body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn submit_job(State(app): State<AppState>, request: Request) -> Result<Response, ApiError> {
    let key = match request.headers().get("idempotency-key") {
        None => None,
        Some(v) => {
            let k = v.to_str().unwrap_or("");
            if k.is_empty() || k.len() > 255 || !k.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(ApiError::BadRequest(
                    "Idempotency-Key: 1 to 255 printable ASCII characters".to_string(),
                ));
            }
            Some(k.to_string())
        }
    };
    let media = media_type(request.headers());
    if media.starts_with("multipart/form-data") {
        check_length(request.headers(), app.settings.max_upload_bytes)?;
        let form = read_form(&app, request).await?;
        let (upload, format) = form
            .file
            .ok_or_else(|| ApiError::BadRequest("multipart body: no file part".to_string()))?;
        let params = match &form.params {
            Some(text) => serde_json::from_str(text)
                .map_err(|e| ApiError::Invalid(format!("params: not JSON: {e}")))?,
            None => json!({}),
        };
        // Everything is checked before anything is stored.
        let checked = check_submission(&params, form.truth.as_deref())?;
        let (recording, new) =
            store_upload(&app.store, upload, format, app.settings.max_frame_pixels).await?;
        let result = submit(&app, &recording.id, checked, key).await;
        if result.is_err() && new {
            let _ = app.store.delete_recording(&recording.id).await;
        }
        return result;
    }
    if !media.starts_with("application/json") {
        drain_body(request.into_body()).await;
        return Err(ApiError::UnsupportedMedia(
            "send application/json naming a recording, or multipart/form-data with a file part"
                .to_string(),
        ));
    }
    check_length(request.headers(), MAX_JSON_BYTES as u64)?;
    let body = axum::body::to_bytes(request.into_body(), MAX_JSON_BYTES)
        .await
        .map_err(|_| ApiError::TooLarge(MAX_JSON_BYTES as u64))?;
    let body: SubmitJob = serde_json::from_slice(&body).map_err(|e| match e.classify() {
        serde_json::error::Category::Data => ApiError::Invalid(format!("job: {e}")),
        _ => ApiError::BadRequest(format!("job: not JSON: {e}")),
    })?;
    let truth = body.truth.as_ref().map(Value::to_string);
    let checked = check_submission(&body.params.unwrap_or_else(|| json!({})), truth.as_deref())?;
    submit(&app, &body.recording_id, checked, key).await
}

/// Parameters and truth that passed their checks.
pub(crate) struct Checked {
    params: Value,
    truth: Option<String>,
}

pub(crate) fn check_submission(params: &Value, truth: Option<&str>) -> Result<Checked, ApiError> {
    params_from_json(params).map_err(ApiError::Invalid)?;
    if let Some(t) = truth {
        Truth::from_json(t.as_bytes()).map_err(|e| ApiError::Invalid(format!("truth: {e}")))?;
    }
    Ok(Checked {
        params: params.clone(),
        truth: truth.map(str::to_string),
    })
}

async fn submit(
    app: &AppState,
    recording_id: &str,
    checked: Checked,
    key: Option<String>,
) -> Result<Response, ApiError> {
    let job = queue_job(app, recording_id, checked, key).await?;
    let mut response = (StatusCode::ACCEPTED, Json(&job)).into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("/v1/jobs/{}", job.id)) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

/// Queues a job for a stored recording with checked parameters, honouring the
/// Idempotency-Key (REST) or request id (gRPC).
pub(crate) async fn queue_job(
    app: &AppState,
    recording_id: &str,
    checked: Checked,
    key: Option<String>,
) -> Result<Job, ApiError> {
    let request =
        json!({"recording_id": recording_id, "params": checked.params, "truth": checked.truth});
    let hash = hex(&Sha256::digest(request.to_string().as_bytes()));
    let outcome = app
        .store
        .submit(&NewJob {
            recording_id: recording_id.to_string(),
            params: checked.params,
            truth: checked.truth,
            max_attempts: app.settings.max_attempts,
            idempotency: key.clone().map(|k| (k, hash)),
            max_queued: app.settings.max_queued,
        })
        .await?;
    let job = match outcome {
        Submitted::Created(job) => {
            app.wake.notify_one();
            job
        }
        Submitted::Replayed(job) => job,
        Submitted::KeyReused => {
            return Err(ApiError::Invalid(format!(
                "Idempotency-Key {:?} was used before with another request",
                key.unwrap_or_default()
            )));
        }
        Submitted::QueueFull => return Err(ApiError::QueueFull(RETRY_AFTER_S)),
        Submitted::NoRecording => {
            return Err(ApiError::Invalid(format!(
                "recording_id: no recording {recording_id:?}"
            )));
        }
    };
    Ok(job)
}

fn path_id(path: Result<Path<String>, PathRejection>) -> Result<String, ApiError> {
    Ok(path?.0)
}

pub(crate) async fn existing_job(app: &AppState, id: &str) -> Result<Job, ApiError> {
    app.store
        .job(id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id:?}")))
}

/// A recording.
#[utoipa::path(get, path = "/v1/recordings/{id}", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    responses((status = 200, body = Recording),
        (status = 404, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_recording(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Recording>, ApiError> {
    let id = path_id(path)?;
    app.store
        .recording(&id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no recording {id:?}")))
}

/// Delete a recording, its bytes and its finished jobs (refused while a job of it is queued or
/// running).
#[utoipa::path(delete, path = "/v1/recordings/{id}", tag = "recordings",
    params(("id" = String, Path, description = "Recording id")),
    responses((status = 204, description = "Deleted"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn delete_recording(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = path_id(path)?;
    deleted(app.store.delete_recording(&id).await?, "recording", &id)
}

fn deleted(outcome: Deleted, what: &str, id: &str) -> Result<StatusCode, ApiError> {
    match outcome {
        Deleted::Done => Ok(StatusCode::NO_CONTENT),
        Deleted::NotFound => Err(ApiError::NotFound(format!("no {what} {id:?}"))),
        Deleted::InUse(why) => Err(ApiError::Conflict(why)),
    }
}

/// Filters and paging of the job list.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    /// Only jobs in this state.
    pub(crate) state: Option<String>,
    /// Only succeeded jobs with this verdict (`star`, `ring`, `mesh`, `tree`, `line`, `unknown`).
    pub(crate) topology: Option<String>,
    /// Only jobs created at or after this time (RFC 3339).
    pub(crate) created_since: Option<String>,
    /// Only jobs created before this time (RFC 3339).
    pub(crate) created_until: Option<String>,
    /// Only jobs of this recording.
    pub(crate) recording_id: Option<String>,
    /// Jobs per page, 1 to 1000 (default 50).
    pub(crate) page_size: Option<i64>,
    /// The `next_page_token` of the previous page.
    pub(crate) page_token: Option<String>,
}

fn time_filter(name: &str, value: Option<&str>) -> Result<Option<i64>, ApiError> {
    value
        .map(|v| {
            parse_rfc3339(v).ok_or_else(|| {
                ApiError::BadRequest(format!(
                    "{name}: {v:?} is not an RFC 3339 time (e.g. 2026-12-14T03:00:00Z)"
                ))
            })
        })
        .transpose()
}

/// List jobs, newest first.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", params(ListQuery),
    responses((status = 200, body = Page<Job>),
        (status = 400, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn list_jobs(
    State(app): State<AppState>,
    query: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Json<Page<Job>>, ApiError> {
    let Query(q) = query?;
    Ok(Json(list_page(&app, q).await?))
}

/// A page of jobs for the filters and paging of `q`, each checked.
pub(crate) async fn list_page(app: &AppState, q: ListQuery) -> Result<Page<Job>, ApiError> {
    let state = q
        .state
        .as_deref()
        .map(|s| {
            JobState::parse(s).ok_or_else(|| {
                ApiError::BadRequest(format!(
                    "state: {s:?} is none of queued, running, succeeded, failed, cancelled"
                ))
            })
        })
        .transpose()?;
    let topology = q
        .topology
        .as_deref()
        .map(|t| {
            t.parse::<Topology>()
                .map(|t| t.as_str().to_string())
                .map_err(|_| {
                    ApiError::BadRequest(format!(
                        "topology: {t:?} is none of star, ring, mesh, tree, line, unknown"
                    ))
                })
        })
        .transpose()?;
    let page_size = q.page_size.unwrap_or(50);
    if !(1..=MAX_PAGE_SIZE).contains(&page_size) {
        return Err(ApiError::BadRequest(format!(
            "page_size: {page_size} is not between 1 and {MAX_PAGE_SIZE}"
        )));
    }
    let after = q
        .page_token
        .as_deref()
        .map(|t| {
            t.parse::<i64>().map_err(|_| {
                ApiError::BadRequest(format!("page_token: {t:?} is not a token from this server"))
            })
        })
        .transpose()?;
    let filter = JobFilter {
        state,
        topology,
        created_since_ms: time_filter("created_since", q.created_since.as_deref())?,
        created_until_ms: time_filter("created_until", q.created_until.as_deref())?,
        recording_id: q.recording_id,
    };
    Ok(app.store.list_jobs(&filter, after, page_size).await?)
}

/// A job: state, stage, progress, and the verdict once succeeded.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, body = Job),
        (status = 404, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_job(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Job>, ApiError> {
    let id = path_id(path)?;
    Ok(Json(existing_job(&app, &id).await?))
}

/// Delete a finished or queued job and its results (refused while it runs).
#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 204, description = "Deleted"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn delete_job(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = path_id(path)?;
    deleted(app.store.delete_job(&id).await?, "job", &id)
}

/// Cancel a job: a queued one at once, a running one within a second.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, description = "Cancelled, or cancelling (still running)", body = Job),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already succeeded or failed", body = Problem,
            content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn cancel_job(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Job>, ApiError> {
    let id = path_id(path)?;
    let job = app
        .store
        .cancel(&id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id:?}")))?;
    if matches!(job.state, JobState::Succeeded | JobState::Failed) {
        return Err(ApiError::Conflict(format!(
            "job {id} already {}",
            job.state.as_str()
        )));
    }
    Ok(Json(job))
}

/// A job that has results, or why it has none.
pub(crate) async fn finished_job(app: &AppState, id: &str) -> Result<Job, ApiError> {
    let job = existing_job(app, id).await?;
    if job.state != JobState::Succeeded {
        let why = match job.state {
            JobState::Failed | JobState::Cancelled => "it will have none",
            _ => "they are ready once it has succeeded",
        };
        return Err(ApiError::Conflict(format!(
            "job {id} is {}: it has no results yet, and {why}",
            job.state.as_str()
        )));
    }
    Ok(job)
}

/// The version-1 report of a succeeded job: the document `swarmtopo analyze
/// --json` prints for the same recording and parameters.
#[utoipa::path(get, path = "/v1/jobs/{id}/report", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, description = "The report", body = Object),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded", body = Problem,
            content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_report(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    finished_job(&app, &id).await?;
    let report = app
        .store
        .report(&id)
        .await?
        .ok_or_else(|| ApiError::Internal(format!("job {id} succeeded without a report")))?;
    // As `swarmtopo analyze --json` prints it, newline included.
    Ok(([(header::CONTENT_TYPE, "application/json")], report + "\n").into_response())
}

/// Output format and filter of the turn list.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct TurnsQuery {
    /// `json` (default) or `csv` (also chosen by `Accept: text/csv`).
    format: Option<String>,
    /// Only this drone's turns.
    drone: Option<String>,
}

fn wants_csv(
    format: Option<&str>,
    headers: &HeaderMap,
    default_csv: bool,
) -> Result<bool, ApiError> {
    match format {
        Some("csv") => Ok(true),
        Some("json") => Ok(false),
        Some(other) => Err(ApiError::BadRequest(format!(
            "format: {other:?} is neither json nor csv"
        ))),
        None => Ok(default_csv
            || headers
                .get(header::ACCEPT)
                .and_then(|v| v.to_str().ok())
                .is_some_and(|a| a.contains("text/csv"))),
    }
}

/// The turn events of a succeeded job (JSON list, or CSV `drone,t,x,y,z,angle_deg`).
#[utoipa::path(get, path = "/v1/jobs/{id}/turns", tag = "jobs",
    params(("id" = String, Path, description = "Job id"), TurnsQuery),
    responses((status = 200, body = Page<StoredTurn>),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_turns(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    query: Result<Query<TurnsQuery>, QueryRejection>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    let Query(q) = query?;
    let csv = wants_csv(q.format.as_deref(), &headers, false)?;
    finished_job(&app, &id).await?;
    let turns = app.store.turns(&id, q.drone.as_deref()).await?;
    if csv {
        let mut out = String::from("drone,t,x,y,z,angle_deg\n");
        for t in &turns {
            out.push_str(&format!(
                "{},{:.3},{:.3},{:.3},{:.3},{:.1}\n",
                csv_field(&spreadsheet_safe(&t.drone)),
                t.t,
                t.x,
                t.y,
                t.z,
                t.angle_deg
            ));
        }
        return Ok(([(header::CONTENT_TYPE, "text/csv")], out).into_response());
    }
    Ok(Json(Page {
        items: turns,
        next_page_token: None,
    })
    .into_response())
}

/// Output format of the graph.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct GraphQuery {
    /// `json` (default: the report's graph with roles) or `nodegraph` (the `{nodes, edges}`
    /// frames of a Grafana node-graph panel).
    format: Option<String>,
}

/// The communication graph of a succeeded job.
#[utoipa::path(get, path = "/v1/jobs/{id}/graph", tag = "jobs",
    params(("id" = String, Path, description = "Job id"), GraphQuery),
    responses((status = 200, description = "nodes, edges (leader to follower), metrics, roles", body = Object),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_graph(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    query: Result<Query<GraphQuery>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let id = path_id(path)?;
    let Query(q) = query?;
    finished_job(&app, &id).await?;
    let report = app.store.report(&id).await?.unwrap_or_default();
    let report: Value = serde_json::from_str(&report)
        .map_err(|e| ApiError::Internal(format!("report of {id}: {e}")))?;
    let graph = &report["graph"];
    let roles = &report["roles"];
    match q.format.as_deref() {
        None | Some("json") => Ok(Json(json!({
            "nodes": graph["nodes"],
            "edges": graph["edges"],
            "metrics": graph["metrics"],
            "roles": roles,
        }))),
        Some("nodegraph") => {
            let nodes: Vec<Value> = graph["nodes"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_str)
                .map(|n| {
                    json!({
                        "id": n,
                        "title": n,
                        "subtitle": roles[n].as_str().unwrap_or(""),
                        "mainstat": graph["metrics"]["degree"][n],
                        "secondarystat": graph["metrics"]["betweenness"][n],
                    })
                })
                .collect();
            let edges: Vec<Value> = graph["edges"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|e| {
                    json!({
                        "id": format!("{}->{}", e["source"].as_str().unwrap_or(""), e["target"].as_str().unwrap_or("")),
                        "source": e["source"],
                        "target": e["target"],
                        "mainstat": e["weight"],
                        "secondarystat": e["lag_s"],
                    })
                })
                .collect();
            Ok(Json(json!({"nodes": nodes, "edges": edges})))
        }
        Some(other) => Err(ApiError::BadRequest(format!(
            "format: {other:?} is neither json nor nodegraph"
        ))),
    }
}

/// The tracks a succeeded job analysed, after tracking (CSV `t,id,x,y,z`).
#[utoipa::path(get, path = "/v1/jobs/{id}/tracks", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, description = "CSV t,id,x,y,z", body = String, content_type = "text/csv"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_tracks(
    State(app): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    finished_job(&app, &id).await?;
    let csv = app.store.tracks_csv(&id).await?.unwrap_or_default();
    Ok(([(header::CONTENT_TYPE, "text/csv")], Body::from(csv)).into_response())
}

/// The span and bucket size of `/v1/stats`.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct StatsQuery {
    /// `hour` or `day` (default).
    bucket: Option<String>,
    /// Only jobs created at or after this time (RFC 3339).
    since: Option<String>,
    /// Only jobs created before this time (RFC 3339).
    until: Option<String>,
}

/// Jobs by state, verdicts by topology, and both over time.
#[utoipa::path(get, path = "/v1/stats", tag = "jobs", params(StatsQuery),
    responses((status = 200, body = Stats),
        (status = 400, body = Problem, content_type = "application/problem+json")),
    security(("bearer" = [])))]
async fn get_stats(
    State(app): State<AppState>,
    query: Result<Query<StatsQuery>, QueryRejection>,
) -> Result<Json<Stats>, ApiError> {
    let Query(q) = query?;
    let bucket_ms = match q.bucket.as_deref() {
        Some("hour") => 3_600_000,
        None | Some("day") => 86_400_000,
        Some(other) => {
            return Err(ApiError::BadRequest(format!(
                "bucket: {other:?} is neither hour nor day"
            )));
        }
    };
    let since = time_filter("since", q.since.as_deref())?;
    let until = time_filter("until", q.until.as_deref())?;
    Ok(Json(app.store.stats(since, until, bucket_ms).await?))
}

/// Prometheus metrics (text exposition format).
#[utoipa::path(get, path = "/metrics", tag = "service",
    responses((status = 200, body = String, content_type = "text/plain")),
    security(("bearer" = [])))]
async fn get_metrics(State(app): State<AppState>) -> Result<Response, ApiError> {
    let by_state = app.store.jobs_by_state().await?;
    let text = app.metrics.render(&by_state, app.settings.workers);
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response())
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "service",
    responses((status = 200, description = "Alive", body = Object)))]
async fn healthz() -> Json<Value> {
    Json(json!({"status": "ok"}))
}

/// Readiness: the database answers and the server is not shutting down.
#[utoipa::path(get, path = "/readyz", tag = "service",
    responses((status = 200, description = "Ready", body = Object),
        (status = 503, body = Problem, content_type = "application/problem+json")))]
async fn readyz(State(app): State<AppState>) -> Result<Json<Value>, ApiError> {
    if *app.shutdown.borrow() {
        return Err(ApiError::Unavailable("shutting down".to_string()));
    }
    app.store
        .check_ready()
        .await
        .map_err(|e| ApiError::Unavailable(format!("not ready: {e}")))?;
    Ok(Json(json!({"status": "ready"})))
}
