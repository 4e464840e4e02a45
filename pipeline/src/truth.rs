//! Ground truth, `truth.json`: the communication graph, the turn times and,
//! optionally, the topology over time.
//!
//! ```json
//! {"topology": "star",
//!  "edges": [["6","1"], ["6","2"]],
//!  "turns": [{"drone": "6", "t": 12.40}],
//!  "segments": [{"start_s": 0.0, "end_s": 150.0, "topology": "ring", "edges": [["4","1"]]}]}
//! ```
//!
//! Beyond the contract's keys, the simulator writes (and this parser accepts) optional detail a
//! checker can use: `drones` (every label), per turn `episode`, `parent` (who passed the
//! manoeuvre on), `angle_deg` (commanded heading change) and `hidden` (the drone was occluded
//! at that moment), and `occlusions` (the intervals in which a drone's rows are missing). Unknown
//! keys are ignored. Labels may be given as integers and become strings.

use serde::{Deserialize, Serialize};

use crate::topology::{Edge, Topology, label};

/// The ground truth of one recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// The topology at the start of the flight (the label of the first segment when there are
    /// several).
    pub topology: Topology,
    /// The communication links at the start of the flight, leader first where there is one.
    pub edges: Vec<Edge>,
    /// Every manoeuvre turn of every drone.
    pub turns: Vec<TruthTurn>,
    /// The topology over time; empty when it never changes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub segments: Vec<TruthSegment>,
    /// Every drone label, when known.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub drones: Vec<String>,
    /// Intervals in which a drone was hidden (its rows are missing).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub occlusions: Vec<Occlusion>,
}

/// One turn of one drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthTurn {
    /// The drone.
    #[serde(deserialize_with = "label")]
    pub drone: String,
    /// When the drone began the turn, seconds.
    pub t: f64,
    /// Which manoeuvre (0-based) the turn belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode: Option<u32>,
    /// The drone that passed the manoeuvre on; absent for the initiator.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "opt_label"
    )]
    pub parent: Option<String>,
    /// The commanded heading change, degrees (signed, counter-clockwise positive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_deg: Option<f64>,
    /// The drone was hidden from the sensor when it turned.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hidden: bool,
}

/// The topology during one interval of the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthSegment {
    /// Start, seconds.
    pub start_s: f64,
    /// End, seconds.
    pub end_s: f64,
    /// The topology in force.
    pub topology: Topology,
    /// The links in force.
    pub edges: Vec<Edge>,
}

/// An interval in which a drone was hidden.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Occlusion {
    /// The drone.
    #[serde(deserialize_with = "label")]
    pub drone: String,
    /// Start, seconds.
    pub start_s: f64,
    /// End, seconds.
    pub end_s: f64,
}

fn opt_label<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    #[derive(Deserialize)]
    struct Wrap(#[serde(deserialize_with = "label")] String);
    Ok(Option::<Wrap>::deserialize(d)?.map(|w| w.0))
}

/// Why a `truth.json` was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    /// The text is not valid JSON, or a key has the wrong type.
    #[error("truth.json line {line}, column {column}: {message}")]
    Json {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What the JSON reader said.
        message: String,
    },
    /// The JSON is well-formed but a value breaks a rule.
    #[error("truth.json {path}: {message}")]
    Invalid {
        /// Where, e.g. `turns[3].t` or `segments[1]`.
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl Truth {
    /// Parses and checks a `truth.json`.
    ///
    /// # Errors
    /// [`TruthError::Json`] for malformed JSON or a mistyped key, with its position;
    /// [`TruthError::Invalid`] for an empty label, a self-link, a segment that ends before it
    /// starts, or a negative occlusion.
    pub fn from_json(bytes: &[u8]) -> Result<Truth, TruthError> {
        let truth: Truth = serde_json::from_slice(bytes).map_err(|e| TruthError::Json {
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        })?;
        truth.validate()?;
        Ok(truth)
    }

    /// Writes the truth as JSON, one key per line and one list item per line, so that the file
    /// reads and diffs well.
    pub fn to_json(&self) -> String {
        fn line<T: Serialize>(value: &T) -> String {
            serde_json::to_string(value).unwrap_or_default()
        }
        fn list<T: Serialize>(items: &[T]) -> String {
            if items.is_empty() {
                return "[]".into();
            }
            let body: Vec<String> = items.iter().map(|i| format!("    {}", line(i))).collect();
            format!("[\n{}\n  ]", body.join(",\n"))
        }
        let mut keys = vec![
            format!("  \"topology\": {}", line(&self.topology)),
            format!("  \"edges\": {}", line(&self.edges)),
            format!("  \"turns\": {}", list(&self.turns)),
        ];
        if !self.segments.is_empty() {
            keys.push(format!("  \"segments\": {}", list(&self.segments)));
        }
        if !self.drones.is_empty() {
            keys.push(format!("  \"drones\": {}", line(&self.drones)));
        }
        if !self.occlusions.is_empty() {
            keys.push(format!("  \"occlusions\": {}", list(&self.occlusions)));
        }
        format!("{{\n{}\n}}\n", keys.join(",\n"))
    }

    /// Number of manoeuvres, from the turns' `episode` numbers (0 when they carry none).
    pub fn episode_count(&self) -> usize {
        self.turns
            .iter()
            .filter_map(|t| t.episode)
            .max()
            .map_or(0, |e| e as usize + 1)
    }

    /// The drone labels, from `drones` or else from the edges and turns, in label order.
    pub fn drone_labels(&self) -> Vec<String> {
        let mut labels: Vec<String> = if self.drones.is_empty() {
            let mut set = std::collections::BTreeSet::new();
            for Edge(a, b) in self
                .edges
                .iter()
                .chain(self.segments.iter().flat_map(|s| &s.edges))
            {
                set.insert(a.clone());
                set.insert(b.clone());
            }
            set.extend(self.turns.iter().map(|t| t.drone.clone()));
            set.into_iter().collect()
        } else {
            self.drones.clone()
        };
        labels.sort_by(|a, b| crate::topology::cmp_labels(a, b));
        labels
    }

    fn validate(&self) -> Result<(), TruthError> {
        let invalid = |path: String, message: &str| TruthError::Invalid {
            path,
            message: message.to_string(),
        };
        let check_edges = |prefix: &str, edges: &[Edge]| -> Result<(), TruthError> {
            for (i, Edge(a, b)) in edges.iter().enumerate() {
                if a.is_empty() || b.is_empty() {
                    return Err(invalid(format!("{prefix}edges[{i}]"), "empty drone label"));
                }
                if a == b {
                    return Err(invalid(
                        format!("{prefix}edges[{i}]"),
                        "a link from a drone to itself",
                    ));
                }
            }
            Ok(())
        };
        check_edges("", &self.edges)?;
        for (i, turn) in self.turns.iter().enumerate() {
            if turn.drone.is_empty() {
                return Err(invalid(format!("turns[{i}].drone"), "empty drone label"));
            }
        }
        for (i, s) in self.segments.iter().enumerate() {
            if s.end_s <= s.start_s {
                return Err(invalid(
                    format!("segments[{i}]"),
                    "end_s must be after start_s",
                ));
            }
            check_edges(&format!("segments[{i}]."), &s.edges)?;
        }
        for (i, o) in self.occlusions.iter().enumerate() {
            if o.end_s < o.start_s {
                return Err(invalid(
                    format!("occlusions[{i}]"),
                    "end_s is before start_s",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_contract_example() {
        let t = Truth::from_json(
            br#"{"topology": "star",
                 "edges": [["6","1"], ["6","2"]],
                 "turns": [{"drone": "6", "t": 12.40}],
                 "segments": [{"start_s": 0.0, "end_s": 150.0, "topology": "ring", "edges": [["4","1"]]}]}"#,
        )
        .unwrap();
        assert_eq!(t.topology, Topology::Star);
        assert_eq!(t.edges[1], Edge::new("6", "2"));
        assert_eq!(t.turns[0].t, 12.4);
        assert_eq!(t.segments[0].topology, Topology::Ring);
        assert_eq!(t.drone_labels(), ["1", "2", "4", "6"]);
    }

    #[test]
    fn round_trips_with_the_optional_detail() {
        let t = Truth {
            topology: Topology::Tree,
            edges: vec![Edge::new("1", "2")],
            turns: vec![TruthTurn {
                drone: "2".into(),
                t: 3.5,
                episode: Some(0),
                parent: Some("1".into()),
                angle_deg: Some(-90.0),
                hidden: true,
            }],
            segments: vec![],
            drones: vec!["1".into(), "2".into()],
            occlusions: vec![Occlusion {
                drone: "2".into(),
                start_s: 3.0,
                end_s: 4.0,
            }],
        };
        assert_eq!(Truth::from_json(t.to_json().as_bytes()).unwrap(), t);
        assert!(
            !t.to_json().contains("segments"),
            "empty lists are left out"
        );
    }

    #[test]
    fn integer_labels_are_accepted() {
        let t = Truth::from_json(
            br#"{"topology":"line","edges":[[1,2]],"turns":[{"drone":1,"t":0,"parent":2}]}"#,
        )
        .unwrap();
        assert_eq!(t.turns[0].drone, "1");
        assert_eq!(t.turns[0].parent.as_deref(), Some("2"));
    }

    fn check_err(json: &str, expected: &str) {
        let err = Truth::from_json(json.as_bytes()).expect_err(json);
        assert!(
            err.to_string().contains(expected),
            "{err} does not contain {expected:?}"
        );
    }

    #[test]
    fn errors_name_the_place() {
        check_err("{", "truth.json line 1, column 1");
        check_err(
            r#"{"topology":"blob","edges":[],"turns":[]}"#,
            "unknown variant `blob`",
        );
        check_err(r#"{"topology":"star","edges":[]}"#, "missing field `turns`");
        check_err(
            r#"{"topology":"star","edges":[["1","1"]],"turns":[]}"#,
            "truth.json edges[0]: a link from a drone to itself",
        );
        check_err(
            r#"{"topology":"star","edges":[],"turns":[{"drone":"","t":1}]}"#,
            "truth.json turns[0].drone: empty drone label",
        );
        check_err(
            r#"{"topology":"star","edges":[],"turns":[],"segments":[{"start_s":5,"end_s":5,"topology":"ring","edges":[]}]}"#,
            "truth.json segments[0]: end_s must be after start_s",
        );
        check_err(
            r#"{"topology":"star","edges":[],"turns":[{"drone":"1","t":"x"}]}"#,
            "line 1, column",
        );
    }
}
