//! The resources of the server's API: what the store returns and REST
//! serves.

use serde::Serialize;
use utoipa::ToSchema;

/// An uploaded recording: a track file or a stereo clip, stored once per distinct content.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Recording {
    /// `rec_` and the first 24 hex digits of the SHA-256.
    pub id: String,
    /// `tracks` or `stereo`.
    pub kind: String,
    /// `csv`, `ndjson`, `zip`, `tar` or `gzip`.
    pub format: String,
    /// Size in bytes.
    pub bytes: i64,
    /// SHA-256 of the content, hex.
    pub sha256: String,
    /// RFC 3339 UTC.
    pub created_at: String,
}

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// A worker holds it.
    Running,
    /// Done; the report is available.
    Succeeded,
    /// Done without a report; `error` says why.
    Failed,
    /// Stopped at a client's request.
    Cancelled,
}

impl JobState {
    /// Every state, in lifecycle order.
    pub const ALL: [JobState; 5] = [
        JobState::Queued,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ];

    /// The state's name, as stored and served.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// The state named `name`, if any.
    pub fn parse(name: &str) -> Option<JobState> {
        JobState::ALL.into_iter().find(|s| s.as_str() == name)
    }

    /// Whether the job can change no more.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
}

/// An analysis of one recording.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Job {
    /// `job_` and 20 random hex digits.
    pub id: String,
    /// The recording analysed.
    pub recording_id: String,
    /// Where the job is.
    pub state: JobState,
    /// The pipeline stage running or last run (`parse`, `track`, `resample`, … `segments`).
    pub stage: Option<String>,
    /// Fraction of the work done, 0 to 1.
    pub progress: f64,
    /// How many times a worker has started it.
    pub attempts: i64,
    /// Why it failed, or why it was cancelled.
    pub error: Option<String>,
    /// The analysis parameters the client set (name to value); the rest are the defaults.
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// Whether ground truth was given (the report then carries an evaluation).
    pub has_truth: bool,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// When a worker first started it.
    pub started_at: Option<String>,
    /// When it reached a final state.
    pub finished_at: Option<String>,
    /// The report's verdict once succeeded: topology, confidence and every template's score.
    #[schema(value_type = Option<Object>)]
    pub verdict: Option<serde_json::Value>,
    /// Drones analysed, once succeeded.
    pub drones: Option<i64>,
    /// Time from the first to the last observation, seconds, once succeeded.
    pub duration_s: Option<f64>,
}

/// A page of a list.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Page<T> {
    /// The items, newest first.
    pub items: Vec<T>,
    /// Pass as `page_token` for the next page; `null` on the last.
    pub next_page_token: Option<String>,
}
