//! Counters for Prometheus `/metrics`, kept in memory by the process (job counts by state come
//! from the store at each scrape).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

/// Requests by (method, route, status): count and seconds spent.
type RequestCounts = BTreeMap<(String, String, u16), (u64, f64)>;

/// Methods counted under their own name.
const KNOWN_METHODS: [&str; 9] = [
    "GET", "HEAD", "POST", "PUT", "DELETE", "CONNECT", "OPTIONS", "TRACE", "PATCH",
];

/// The process's counters.
#[derive(Debug, Default)]
pub struct Metrics {
    /// Workers running a job now.
    pub busy_workers: AtomicI64,
    requests: Mutex<RequestCounts>,
    jobs: Mutex<BTreeMap<&'static str, (u64, f64)>>,
}

impl Metrics {
    /// Counts a request: method, route template (e.g. `/v1/jobs/{id}`), status, duration. A
    /// method outside the standard ones counts as `other`, so no client can grow the label set.
    pub fn request(&self, method: &str, route: &str, status: u16, took: Duration) {
        let method = KNOWN_METHODS
            .iter()
            .find(|m| **m == method)
            .copied()
            .unwrap_or("other");
        if let Ok(mut m) = self.requests.lock() {
            let e = m
                .entry((method.to_string(), route.to_string(), status))
                .or_default();
            e.0 += 1;
            e.1 += took.as_secs_f64();
        }
    }

    /// Counts a job a worker of this process ended, by how it ended.
    pub fn job_finished(&self, outcome: &'static str, took: Duration) {
        if let Ok(mut m) = self.jobs.lock() {
            let e = m.entry(outcome).or_default();
            e.0 += 1;
            e.1 += took.as_secs_f64();
        }
    }

    /// The Prometheus text exposition, with the store's job counts.
    pub fn render(&self, jobs_by_state: &BTreeMap<String, i64>, workers: usize) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# HELP swarmtopo_jobs Jobs in the store, by state.");
        let _ = writeln!(s, "# TYPE swarmtopo_jobs gauge");
        for (state, n) in jobs_by_state {
            let _ = writeln!(s, "swarmtopo_jobs{{state=\"{state}\"}} {n}");
        }
        let _ = writeln!(s, "# HELP swarmtopo_workers Workers of this process.");
        let _ = writeln!(s, "# TYPE swarmtopo_workers gauge");
        let _ = writeln!(s, "swarmtopo_workers {workers}");
        let _ = writeln!(
            s,
            "# HELP swarmtopo_workers_busy Workers running a job now."
        );
        let _ = writeln!(s, "# TYPE swarmtopo_workers_busy gauge");
        let _ = writeln!(
            s,
            "swarmtopo_workers_busy {}",
            self.busy_workers.load(Ordering::Relaxed)
        );
        let _ = writeln!(
            s,
            "# HELP swarmtopo_job_runs_total Job runs this process ended, by outcome."
        );
        let _ = writeln!(s, "# TYPE swarmtopo_job_runs_total counter");
        let jobs = self.jobs.lock().map(|m| m.clone()).unwrap_or_default();
        for (outcome, (n, _)) in &jobs {
            let _ = writeln!(s, "swarmtopo_job_runs_total{{outcome=\"{outcome}\"}} {n}");
        }
        let _ = writeln!(
            s,
            "# HELP swarmtopo_job_run_seconds_total Time spent in job runs, by outcome."
        );
        let _ = writeln!(s, "# TYPE swarmtopo_job_run_seconds_total counter");
        for (outcome, (_, secs)) in &jobs {
            let _ = writeln!(
                s,
                "swarmtopo_job_run_seconds_total{{outcome=\"{outcome}\"}} {secs:.6}"
            );
        }
        let requests = self.requests.lock().map(|m| m.clone()).unwrap_or_default();
        let _ = writeln!(
            s,
            "# HELP swarmtopo_http_requests_total HTTP requests served."
        );
        let _ = writeln!(s, "# TYPE swarmtopo_http_requests_total counter");
        for ((method, route, status), (n, _)) in &requests {
            let _ = writeln!(
                s,
                "swarmtopo_http_requests_total{{method=\"{method}\",route=\"{route}\",status=\"{status}\"}} {n}"
            );
        }
        let _ = writeln!(
            s,
            "# HELP swarmtopo_http_request_seconds_total Time spent serving HTTP requests."
        );
        let _ = writeln!(s, "# TYPE swarmtopo_http_request_seconds_total counter");
        for ((method, route, status), (_, secs)) in &requests {
            let _ = writeln!(
                s,
                "swarmtopo_http_request_seconds_total{{method=\"{method}\",route=\"{route}\",status=\"{status}\"}} {secs:.6}"
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn made_up_methods_share_one_label() {
        let m = Metrics::default();
        for i in 0..1000 {
            m.request(&format!("X{i}"), "unmatched", 405, Duration::ZERO);
        }
        m.request("GET", "/healthz", 200, Duration::ZERO);
        let text = m.render(&BTreeMap::new(), 1);
        assert!(text.contains(
            "swarmtopo_http_requests_total{method=\"other\",route=\"unmatched\",status=\"405\"} 1000"
        ));
        assert!(text.contains("method=\"GET\""));
        assert!(!text.contains("X1"), "{text}");
    }
}
