-- 0001: recordings, the job queue, and the results of each job.

-- An uploaded recording. Content-addressed: the same bytes are one recording. The bytes are the
-- file `recordings/<sha256>` in the data dir.
CREATE TABLE recordings (
    id          TEXT PRIMARY KEY,
    sha256      TEXT NOT NULL UNIQUE,
    kind        TEXT NOT NULL CHECK (kind IN ('tracks', 'stereo')),
    format      TEXT NOT NULL,              -- csv | ndjson | zip | tar | gzip
    bytes       INTEGER NOT NULL,
    created_at  TEXT NOT NULL,
    created_ms  INTEGER NOT NULL
);

-- A job is also its own queue entry: workers claim the oldest queued job with a lease
-- (lease_owner, lease_expires_ms), renew it while they run, and a rescuer puts a job whose lease
-- ran out back in the queue (or fails it once attempts reach max_attempts).
CREATE TABLE jobs (
    seq               INTEGER PRIMARY KEY AUTOINCREMENT,  -- queue order and page cursor
    id                TEXT NOT NULL UNIQUE,
    recording_id      TEXT NOT NULL REFERENCES recordings (id),
    state             TEXT NOT NULL
                      CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    stage             TEXT,
    progress          REAL NOT NULL DEFAULT 0,
    attempts          INTEGER NOT NULL DEFAULT 0,
    max_attempts      INTEGER NOT NULL,
    error             TEXT,
    params            TEXT NOT NULL,            -- JSON object: the parameters the client set
    truth             TEXT,                     -- truth.json, when the client gave one
    cancel_requested  INTEGER NOT NULL DEFAULT 0,
    lease_owner       TEXT,
    lease_expires_ms  INTEGER,
    created_at        TEXT NOT NULL,
    created_ms        INTEGER NOT NULL,
    started_at        TEXT,
    finished_at       TEXT,
    topology          TEXT,                     -- the verdict, once succeeded
    verdict           TEXT                      -- JSON: the report's verdict, once succeeded
);
CREATE INDEX jobs_by_state ON jobs (state, seq);
CREATE INDEX jobs_by_created ON jobs (created_ms);

-- Idempotency-Key of a job submission: a retry with the same key and the same request returns
-- the first job; the same key with another request is refused.
CREATE TABLE idempotency_keys (
    key             TEXT PRIMARY KEY,
    request_sha256  TEXT NOT NULL,
    job_id          TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    created_at      TEXT NOT NULL
);

-- The version-1 report, verbatim, and the tracks the analysis used (CSV t,id,x,y,z).
CREATE TABLE reports (
    job_id      TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    report      TEXT NOT NULL,
    tracks_csv  BLOB NOT NULL
);

-- Every major turn the analysis found, in the report's order.
CREATE TABLE turn_events (
    job_id     TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    n          INTEGER NOT NULL,
    drone      TEXT NOT NULL,
    t          REAL NOT NULL,              -- seconds
    x          REAL NOT NULL,              -- metres
    y          REAL NOT NULL,
    z          REAL NOT NULL,
    angle_deg  REAL NOT NULL,
    PRIMARY KEY (job_id, n)
);

-- The communication graph: leader (source) to follower (target).
CREATE TABLE graph_edges (
    job_id   TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    source   TEXT NOT NULL,
    target   TEXT NOT NULL,
    weight   REAL NOT NULL,
    support  REAL NOT NULL,
    lag_s    REAL NOT NULL,
    PRIMARY KEY (job_id, source, target)
);

-- The graph's metrics (density, clustering, degree per drone as JSON).
CREATE TABLE graph_metrics (
    job_id      TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    density     REAL NOT NULL,
    clustering  REAL NOT NULL,
    degree      TEXT NOT NULL
);

-- The verdict and the role pattern.
CREATE TABLE verdicts (
    job_id      TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    topology    TEXT NOT NULL,
    confidence  REAL NOT NULL,
    scores      TEXT NOT NULL,             -- JSON object template -> score
    signature   TEXT NOT NULL,             -- JSON array
    share       REAL NOT NULL,
    episodes    INTEGER NOT NULL
);

-- The topology over time.
CREATE TABLE segments (
    job_id      TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    n           INTEGER NOT NULL,
    start_s     REAL NOT NULL,
    end_s       REAL NOT NULL,
    topology    TEXT NOT NULL,
    confidence  REAL NOT NULL,
    PRIMARY KEY (job_id, n)
);
