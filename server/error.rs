//! The server's one API error, mapped to HTTP status codes in one place and sent as RFC 9457
//! `application/problem+json`. Internal errors are logged with their cause; the client sees
//! only that something went wrong on the server's side.

use axum::extract::multipart::MultipartError;
use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::store::StoreError;

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The request is malformed (a bad query parameter, a broken multipart body).
    #[error("{0}")]
    BadRequest(String),
    /// No bearer token, or the wrong one.
    #[error("this route needs `Authorization: Bearer <token>` with the {0} token")]
    Unauthorized(&'static str),
    /// No such resource.
    #[error("{0}")]
    NotFound(String),
    /// The route exists but not with this method.
    #[error("method not allowed on this route")]
    MethodNotAllowed,
    /// The resource's state forbids it (a report of an unfinished job, deleting a running one).
    #[error("{0}")]
    Conflict(String),
    /// The body is over the limit, in bytes.
    #[error("the body is larger than the limit of {0} bytes")]
    TooLarge(u64),
    /// The body's media type is not one this route takes.
    #[error("{0}")]
    UnsupportedMedia(String),
    /// The body is well-formed but its content is wrong (names what and where).
    #[error("{0}")]
    Invalid(String),
    /// The client stopped sending its request part-way.
    #[error("{0}")]
    RequestTimeout(String),
    /// The disk is full: the request could not be stored.
    #[error("{0}")]
    InsufficientStorage(String),
    /// Too many jobs are waiting; retry after this many seconds.
    #[error("the job queue is full; retry in {0} s")]
    QueueFull(u64),
    /// The server cannot serve now (the database does not answer, or it is shutting down).
    #[error("{0}")]
    Unavailable(String),
    /// A fault on the server's side; the cause is logged, not sent.
    #[error("internal error: {0}")]
    Internal(String),
}

/// The RFC 9457 body.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Problem {
    /// A URI naming the kind of problem, e.g. `urn:swarmtopo:problem:queue-full`.
    #[serde(rename = "type")]
    pub kind: String,
    /// The kind, in words.
    pub title: String,
    /// The HTTP status.
    pub status: u16,
    /// This occurrence, in words: what is wrong and where.
    pub detail: String,
}

/// Longest problem detail (or stored job error) sent back, bytes: a message that quotes a
/// client's input never echoes megabytes of it.
pub const MAX_DETAIL_BYTES: usize = 400;

pub use swarmtopo_pipeline::tracks::cut;

impl ApiError {
    /// The HTTP status and the problem's short name.
    pub fn status_code(&self) -> (StatusCode, &'static str) {
        match self {
            ApiError::BadRequest(_) => (StatusCode::BAD_REQUEST, "bad-request"),
            ApiError::Unauthorized(_) => (StatusCode::UNAUTHORIZED, "unauthorized"),
            ApiError::NotFound(_) => (StatusCode::NOT_FOUND, "not-found"),
            ApiError::MethodNotAllowed => (StatusCode::METHOD_NOT_ALLOWED, "method-not-allowed"),
            ApiError::Conflict(_) => (StatusCode::CONFLICT, "conflict"),
            ApiError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "too-large"),
            ApiError::UnsupportedMedia(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported-media-type")
            }
            ApiError::Invalid(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid"),
            ApiError::RequestTimeout(_) => (StatusCode::REQUEST_TIMEOUT, "request-timeout"),
            ApiError::QueueFull(_) => (StatusCode::TOO_MANY_REQUESTS, "queue-full"),
            ApiError::InsufficientStorage(_) => {
                (StatusCode::INSUFFICIENT_STORAGE, "insufficient-storage")
            }
            ApiError::Unavailable(_) => (StatusCode::SERVICE_UNAVAILABLE, "unavailable"),
            ApiError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        }
    }

    /// The problem body the client sees; its detail is cut to [`MAX_DETAIL_BYTES`].
    pub fn problem(&self) -> Problem {
        let (status, slug) = self.status_code();
        let detail = match self {
            ApiError::Internal(_) => "the server failed; the cause is in its log".to_string(),
            other => cut(&other.to_string(), MAX_DETAIL_BYTES),
        };
        Problem {
            kind: format!("urn:swarmtopo:problem:{slug}"),
            title: status.canonical_reason().unwrap_or("error").to_string(),
            status: status.as_u16(),
            detail,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(cause) = &self {
            tracing::error!(%cause, "request failed");
        }
        let (status, _) = self.status_code();
        let body = serde_json::to_vec(&self.problem()).unwrap_or_default();
        let mut response = (status, body).into_response();
        let headers = response.headers_mut();
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        match &self {
            ApiError::QueueFull(secs) => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(*secs));
            }
            ApiError::Unauthorized(_) => {
                headers.insert(
                    header::WWW_AUTHENTICATE,
                    HeaderValue::from_static("Bearer realm=\"swarmtopo\""),
                );
            }
            // Refused while the body was still arriving: the rest of it is not read, so the
            // connection cannot carry another request, and the client must not reuse it.
            ApiError::TooLarge(_)
            | ApiError::InsufficientStorage(_)
            | ApiError::RequestTimeout(_) => {
                headers.insert(header::CONNECTION, HeaderValue::from_static("close"));
            }
            _ => {}
        }
        response
    }
}

impl ApiError {
    /// A request body that broke off: 408 when it went silent past the body timeout, else 400.
    pub fn body_broke(e: &(dyn std::error::Error + 'static)) -> ApiError {
        let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(e);
        while let Some(c) = cause {
            if c.is::<tower_http::timeout::TimeoutError>() {
                return ApiError::RequestTimeout(
                    "the body stopped arriving for longer than the body timeout \
                     (--body-timeout-secs)"
                        .to_string(),
                );
            }
            cause = c.source();
        }
        ApiError::BadRequest(format!("reading the body: {e}"))
    }
}

/// The message a full disk gets: the client may retry once space is freed.
const DISK_FULL: &str = "the server's disk is full: nothing was stored; retry once space is freed";

/// Whether an I/O error says the disk is full.
pub fn is_disk_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull || e.raw_os_error() == Some(ENOSPC)
}

/// `ENOSPC` on Linux and the BSDs.
const ENOSPC: i32 = 28;

impl ApiError {
    /// A failed write to `path`: 507 when the disk is full, else internal.
    pub fn io(path: &std::path::Path, e: &std::io::Error) -> ApiError {
        if is_disk_full(e) {
            tracing::error!(path = %path.display(), "disk full");
            ApiError::InsufficientStorage(DISK_FULL.to_string())
        } else {
            ApiError::Internal(format!("{}: {e}", path.display()))
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        if e.is_disk_full() {
            tracing::error!(error = %e, "disk full");
            return ApiError::InsufficientStorage(DISK_FULL.to_string());
        }
        ApiError::Internal(e.to_string())
    }
}

impl From<JsonRejection> for ApiError {
    fn from(e: JsonRejection) -> Self {
        match e {
            JsonRejection::MissingJsonContentType(_) => ApiError::UnsupportedMedia(
                "send the body as application/json (or multipart/form-data with a file)"
                    .to_string(),
            ),
            JsonRejection::JsonSyntaxError(e) => {
                ApiError::BadRequest(format!("JSON: {}", e.body_text()))
            }
            JsonRejection::JsonDataError(e) => {
                ApiError::Invalid(format!("JSON: {}", e.body_text()))
            }
            JsonRejection::BytesRejection(_) => {
                ApiError::BadRequest("the body could not be read (too large?)".to_string())
            }
            other => ApiError::BadRequest(other.body_text()),
        }
    }
}

impl From<QueryRejection> for ApiError {
    fn from(e: QueryRejection) -> Self {
        ApiError::BadRequest(format!("query string: {}", e.body_text()))
    }
}

impl From<PathRejection> for ApiError {
    fn from(e: PathRejection) -> Self {
        ApiError::BadRequest(format!("path: {}", e.body_text()))
    }
}

impl From<MultipartError> for ApiError {
    fn from(e: MultipartError) -> Self {
        ApiError::BadRequest(format!("multipart body: {}", e.body_text()))
    }
}

impl From<ApiError> for tonic::Status {
    fn from(e: ApiError) -> Self {
        use tonic::Code;
        let code = match &e {
            ApiError::BadRequest(_) | ApiError::Invalid(_) | ApiError::UnsupportedMedia(_) => {
                Code::InvalidArgument
            }
            ApiError::Unauthorized(_) => Code::Unauthenticated,
            ApiError::NotFound(_) => Code::NotFound,
            ApiError::MethodNotAllowed => Code::Unimplemented,
            ApiError::Conflict(_) => Code::FailedPrecondition,
            ApiError::TooLarge(_) | ApiError::QueueFull(_) | ApiError::InsufficientStorage(_) => {
                Code::ResourceExhausted
            }
            ApiError::RequestTimeout(_) => Code::DeadlineExceeded,
            ApiError::Unavailable(_) => Code::Unavailable,
            ApiError::Internal(cause) => {
                tracing::error!(%cause, "call failed");
                Code::Internal
            }
        };
        tonic::Status::new(code, e.problem().detail)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_507_and_other_failures_are_500() {
        let path = std::path::Path::new("/data/tmp/upload_1");
        let full = ApiError::io(path, &std::io::Error::from_raw_os_error(ENOSPC));
        assert_eq!(full.status_code().0, StatusCode::INSUFFICIENT_STORAGE);
        assert!(full.problem().detail.contains("disk is full"));
        let other = ApiError::io(path, &std::io::Error::from_raw_os_error(5));
        assert_eq!(other.status_code().0, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(
            !other.problem().detail.contains("/data"),
            "causes stay in the log"
        );
    }

    #[test]
    fn long_details_are_cut_at_a_character_boundary() {
        let text = "é".repeat(1000);
        let c = cut(&text, MAX_DETAIL_BYTES);
        assert!(
            c.len() < MAX_DETAIL_BYTES + 40 && c.ends_with("(2000 bytes in all)"),
            "{c}"
        );
        assert_eq!(cut("short", MAX_DETAIL_BYTES), "short");
    }
}
