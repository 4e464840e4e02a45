//! Track streams: CSV or NDJSON bytes to [`TrackInput`], and back.
//!
//! A row is one observation `t, id, x, y, z`: time in seconds, a drone label, a position in
//! metres in a world frame with z up. CSV needs a header row naming the columns, in any order;
//! other columns are ignored. NDJSON has one JSON object per line with the same keys. Rows may
//! come in any order. When there is no `id` column (or no `id` key), or every `id` is empty,
//! the rows are unlabeled detections and the tracker assigns identities; an `id` empty on some
//! rows and not on others is an error, since nothing would tell those rows apart.
//!
//! Every error names the line (1-based, as an editor shows it) and the field.

use serde::{Deserialize, Serialize};

mod read;

/// One observation: time (s) and position (m, world frame, z up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    /// Time, seconds.
    pub t: f64,
    /// East, metres.
    pub x: f64,
    /// North, metres.
    pub y: f64,
    /// Up, metres.
    pub z: f64,
}

/// The observations of one drone, in strictly increasing time.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// The drone's label.
    pub id: String,
    /// The observations, sorted by `t`, no two at the same time.
    pub points: Vec<TrackPoint>,
}

/// Labeled tracks: one [`Track`] per drone, sorted by label ([`cmp_labels`](crate::topology::cmp_labels)).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tracks {
    /// One track per drone.
    pub tracks: Vec<Track>,
}

impl Tracks {
    /// Number of observations over all drones.
    pub fn point_count(&self) -> usize {
        self.tracks.iter().map(|t| t.points.len()).sum()
    }

    /// The earliest and latest time over all drones, or `None` when there are no points.
    pub fn time_span(&self) -> Option<(f64, f64)> {
        let mut it = self
            .tracks
            .iter()
            .flat_map(|t| t.points.iter().map(|p| p.t));
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), t| (lo.min(t), hi.max(t))))
    }

    /// The track of drone `id`.
    pub fn get(&self, id: &str) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }
}

/// Unlabeled detections: positions without identities, sorted by time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detections {
    /// The detections, sorted by `t` (rows at the same time keep their input order).
    pub points: Vec<TrackPoint>,
}

/// What a track stream holds.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackInput {
    /// Every row carries a drone label.
    Labeled(Tracks),
    /// No row carries a label.
    Unlabeled(Detections),
}

/// The two track-stream encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackFormat {
    /// Comma-separated values with a header row.
    Csv,
    /// One JSON object per line.
    Ndjson,
}

impl TrackFormat {
    /// Guesses the encoding from the content: NDJSON when the first non-blank character is `{`,
    /// else CSV.
    pub fn sniff(bytes: &[u8]) -> TrackFormat {
        let body = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        match body.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{') => TrackFormat::Ndjson,
            _ => TrackFormat::Csv,
        }
    }
}

/// Caps that protect the parser from inputs too large to analyse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParseLimits {
    /// Most data rows accepted.
    pub max_rows: usize,
    /// Most distinct drone labels accepted.
    pub max_drones: usize,
    /// Most columns in a CSV header, or keys in an NDJSON object.
    pub max_columns: usize,
}

impl Default for ParseLimits {
    /// 20 million rows (a 50-drone swarm at 30 Hz for over three hours), 1000 drones and 256
    /// columns.
    fn default() -> Self {
        ParseLimits {
            max_rows: 20_000_000,
            max_drones: 1000,
            max_columns: 256,
        }
    }
}

/// Longest piece of the input an error message repeats, in bytes.
const SHOWN_BYTES: usize = 120;

/// `text` as an error message shows it: [`cut`] to [`SHOWN_BYTES`].
pub(crate) fn shown(text: &str) -> String {
    cut(text, SHOWN_BYTES)
}

/// `text` cut to at most `max` bytes at a character boundary, saying how long it was: what a
/// message quoting untrusted input repeats of it.
pub fn cut(text: &str, max: usize) -> String {
    if text.len() <= max {
        return text.to_string();
    }
    let mut end = max;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… ({} bytes in all)", &text[..end], text.len())
}

/// Column names or keys as an error message lists them: comma-separated, cut short.
fn listed<'a>(names: impl IntoIterator<Item = &'a str>) -> String {
    shown(&names.into_iter().collect::<Vec<_>>().join(","))
}

/// Why a track stream was refused. Lines are 1-based.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackParseError {
    /// The input holds nothing but whitespace.
    #[error("the track stream is empty")]
    Empty,
    /// The first CSV line is data, not column names.
    #[error("line 1: missing header: expected column names such as t,id,x,y,z, found {found:?}")]
    MissingHeader {
        /// The first line as read.
        found: String,
    },
    /// A required column is not in the header (CSV) or a required key is absent (NDJSON).
    #[error("line {line}: missing column {column:?} (columns: {found})")]
    MissingColumn {
        /// Line of the header, or of the NDJSON object.
        line: usize,
        /// The column that is required.
        column: &'static str,
        /// The columns or keys that were found, comma-separated.
        found: String,
    },
    /// A column name appears twice in the header.
    #[error("line 1: column {column:?} appears twice in the header")]
    DuplicateColumn {
        /// The repeated name.
        column: String,
    },
    /// A CSV row has a different number of fields than the header.
    #[error("line {line}: {found} fields, but the header has {expected}")]
    FieldCount {
        /// The row's line.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields in the row.
        found: usize,
    },
    /// A field that must be a number is not one.
    #[error("line {line}, field {field:?}: {value:?} is not a number")]
    NotANumber {
        /// The row's line.
        line: usize,
        /// The field.
        field: &'static str,
        /// The text found.
        value: String,
    },
    /// A numeric field is NaN or infinite.
    #[error("line {line}, field {field:?}: {value:?} is not finite")]
    NotFinite {
        /// The row's line.
        line: usize,
        /// The field.
        field: &'static str,
        /// The text found.
        value: String,
    },
    /// An `id` has a type other than string or integer (NDJSON).
    #[error("line {line}, field \"id\": {value} is not a string or an integer")]
    BadId {
        /// The row's line.
        line: usize,
        /// The JSON value found.
        value: String,
    },
    /// Some rows carry a label and others do not.
    #[error(
        "line {unlabeled_line}, field \"id\": empty, but line {labeled_line} has an id; \
         either every row carries an id or none does"
    )]
    MixedIds {
        /// A row with a label.
        labeled_line: usize,
        /// A row without one.
        unlabeled_line: usize,
    },
    /// The same drone is observed twice at the same time.
    #[error("line {line}: drone {drone:?} already has a point at t = {t} (line {first_line})")]
    DuplicateSample {
        /// The drone.
        drone: String,
        /// The time, seconds.
        t: f64,
        /// The first row.
        first_line: usize,
        /// The repeated row.
        line: usize,
    },
    /// The input has a header but no data rows.
    #[error("the track stream has no data rows")]
    NoRows,
    /// More rows than [`ParseLimits::max_rows`].
    #[error("line {line}: more than {limit} rows")]
    TooManyRows {
        /// The cap.
        limit: usize,
        /// The first row past it.
        line: usize,
    },
    /// More columns or keys than [`ParseLimits::max_columns`].
    #[error("line {line}: {found} columns, more than the {limit} accepted")]
    TooManyColumns {
        /// The header's line, or the NDJSON object's.
        line: usize,
        /// Columns found.
        found: usize,
        /// The cap.
        limit: usize,
    },
    /// More distinct labels than [`ParseLimits::max_drones`].
    #[error("line {line}: more than {limit} distinct drones")]
    TooManyDrones {
        /// The cap.
        limit: usize,
        /// The row that named one drone too many.
        line: usize,
    },
    /// A field or line is not valid UTF-8.
    #[error("line {line}: not valid UTF-8")]
    NotUtf8 {
        /// The line.
        line: usize,
    },
    /// The CSV is malformed (for example an unterminated quote).
    #[error("line {line}: malformed CSV: {message}")]
    Csv {
        /// The line where the reader stopped.
        line: usize,
        /// What the reader said.
        message: String,
    },
    /// An NDJSON line is not a JSON object.
    #[error("line {line}: {message}")]
    Json {
        /// The line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

impl TrackParseError {
    /// The line the error names, if it names one.
    pub fn line(&self) -> Option<usize> {
        use TrackParseError as E;
        match self {
            E::MissingColumn { line, .. }
            | E::FieldCount { line, .. }
            | E::NotANumber { line, .. }
            | E::NotFinite { line, .. }
            | E::BadId { line, .. }
            | E::DuplicateSample { line, .. }
            | E::TooManyRows { line, .. }
            | E::TooManyColumns { line, .. }
            | E::TooManyDrones { line, .. }
            | E::NotUtf8 { line }
            | E::Csv { line, .. }
            | E::Json { line, .. } => Some(*line),
            E::MixedIds {
                labeled_line,
                unlabeled_line,
            } => Some(*labeled_line.max(unlabeled_line)),
            E::MissingHeader { .. } | E::DuplicateColumn { .. } => Some(1),
            E::Empty | E::NoRows => None,
        }
    }
}

/// Parses a track stream, CSV or NDJSON as [`TrackFormat::sniff`] decides.
///
/// # Errors
/// A [`TrackParseError`] naming the first line and field that is wrong.
pub fn parse_tracks(bytes: &[u8], limits: ParseLimits) -> Result<TrackInput, TrackParseError> {
    match TrackFormat::sniff(bytes) {
        TrackFormat::Csv => parse_csv(bytes, limits),
        TrackFormat::Ndjson => parse_ndjson(bytes, limits),
    }
}

/// The required numeric columns, in the order they are reported.
const NUMERIC: [&str; 4] = ["t", "x", "y", "z"];

/// Parses CSV with a header row: the column names (any order, any case), then one row per
/// observation. Large inputs are read on every core.
///
/// # Errors
/// A [`TrackParseError`] naming the first line and field that is wrong.
pub fn parse_csv(bytes: &[u8], limits: ParseLimits) -> Result<TrackInput, TrackParseError> {
    read::parse_csv(body_of(bytes)?, limits, read::Split::cores())
}

/// Parses NDJSON: one object per non-blank line with keys `t`, `x`, `y`, `z` (numbers) and
/// optionally `id` (string, integer, or null). Large inputs are read on every core.
///
/// # Errors
/// A [`TrackParseError`] naming the first line and field that is wrong.
pub fn parse_ndjson(bytes: &[u8], limits: ParseLimits) -> Result<TrackInput, TrackParseError> {
    read::parse_ndjson(body_of(bytes)?, limits, read::Split::cores())
}

/// `bytes` without a leading UTF-8 byte-order mark, refused when nothing but whitespace is left.
fn body_of(bytes: &[u8]) -> Result<&[u8], TrackParseError> {
    let body = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(TrackParseError::Empty);
    }
    Ok(body)
}

/// Writes rows of points as CSV or NDJSON with every number in its shortest form that reads
/// back to the same `f64`: what a track file, a smoothed path or a stored recording holds is
/// exactly the points, and reading it back gives them again. The one writer of track rows.
pub struct RowWriter {
    out: Vec<u8>,
    format: TrackFormat,
    labeled: bool,
    number: ryu::Buffer,
}

impl RowWriter {
    /// A writer of rows with a drone label (`t,id,x,y,z`) or without (`t,x,y,z`); a CSV
    /// writer starts with the header.
    pub fn new(format: TrackFormat, labeled: bool) -> Self {
        let mut out = Vec::new();
        if format == TrackFormat::Csv {
            out.extend_from_slice(if labeled {
                b"t,id,x,y,z\n".as_slice()
            } else {
                b"t,x,y,z\n".as_slice()
            });
        }
        RowWriter {
            out,
            format,
            labeled,
            number: ryu::Buffer::new(),
        }
    }

    /// Appends one row; `id` is written only by a labeled writer (quoted as its format needs).
    pub fn row(&mut self, t: f64, id: &str, [x, y, z]: [f64; 3]) {
        let csv = self.format == TrackFormat::Csv;
        if !csv {
            self.out.extend_from_slice(b"{\"t\":");
        }
        self.number(t);
        if self.labeled {
            if csv {
                self.out.push(b',');
                self.out.extend_from_slice(csv_field(id).as_bytes());
            } else {
                self.out.extend_from_slice(b",\"id\":");
                // Writing a string into a Vec cannot fail.
                let _ = serde_json::to_writer(&mut self.out, id);
            }
        }
        let keys: [&[u8]; 3] = [b",\"x\":", b",\"y\":", b",\"z\":"];
        for (key, v) in keys.into_iter().zip([x, y, z]) {
            self.out.extend_from_slice(if csv { b"," } else { key });
            self.number(v);
        }
        self.out
            .extend_from_slice(if csv { b"\n".as_slice() } else { b"}\n" });
    }

    fn number(&mut self, v: f64) {
        // Track numbers are finite (the parser refuses others); a stray one is written as
        // `NaN` or `inf`, which the parser then names as not finite.
        self.out.extend_from_slice(self.number.format(v).as_bytes());
    }

    /// Bytes written so far.
    pub fn len(&self) -> usize {
        self.out.len()
    }

    /// Whether nothing, not even a header, was written.
    pub fn is_empty(&self) -> bool {
        self.out.is_empty()
    }

    /// The text written.
    pub fn finish(self) -> String {
        // Only ASCII, labels (valid UTF-8) and serde_json's output were written.
        String::from_utf8(self.out).unwrap_or_default()
    }
}

/// Writes labeled tracks as CSV `t,id,x,y,z`, rows ordered by time, then by label.
pub fn tracks_to_csv(tracks: &Tracks) -> String {
    write_rows(tracks, TrackFormat::Csv, |id| id.into())
}

/// [`tracks_to_csv`] for people to open in a spreadsheet: labels are [`spreadsheet_safe`].
/// (Read back, such a label keeps its apostrophe: exports are for reading, not re-analysis.)
pub fn tracks_to_export_csv(tracks: &Tracks) -> String {
    write_rows(tracks, TrackFormat::Csv, spreadsheet_safe)
}

/// Writes labeled tracks as NDJSON, rows ordered by time, then by label.
pub fn tracks_to_ndjson(tracks: &Tracks) -> String {
    write_rows(tracks, TrackFormat::Ndjson, |id| id.into())
}

fn write_rows<'a>(
    tracks: &'a Tracks,
    format: TrackFormat,
    label: impl Fn(&'a str) -> std::borrow::Cow<'a, str>,
) -> String {
    let mut w = RowWriter::new(format, true);
    for (id, p) in rows_in_time_order(tracks) {
        w.row(p.t, &label(id), [p.x, p.y, p.z]);
    }
    w.finish()
}

/// A cell a spreadsheet would run as a formula (one starting with `=`, `+`, `@`, a tab or a
/// carriage return, or `-` not starting a number) with an apostrophe put before it, as OWASP
/// advises for CSV exports; any other text as it is.
pub fn spreadsheet_safe(text: &str) -> std::borrow::Cow<'_, str> {
    let risky = match text.chars().next() {
        Some('=' | '+' | '@' | '\t' | '\r') => true,
        Some('-') => text.parse::<f64>().is_err(),
        _ => false,
    };
    if risky {
        format!("'{text}").into()
    } else {
        text.into()
    }
}

/// Writes unlabeled detections as CSV `t,x,y,z`, in their stored order.
pub fn detections_to_csv(detections: &Detections) -> String {
    write_detections(detections, TrackFormat::Csv)
}

/// Writes unlabeled detections as NDJSON, in their stored order.
pub fn detections_to_ndjson(detections: &Detections) -> String {
    write_detections(detections, TrackFormat::Ndjson)
}

fn write_detections(detections: &Detections, format: TrackFormat) -> String {
    let mut w = RowWriter::new(format, false);
    for p in &detections.points {
        w.row(p.t, "", [p.x, p.y, p.z]);
    }
    w.finish()
}

/// Every (label, point), ordered by time and then by the tracks' order.
fn rows_in_time_order(tracks: &Tracks) -> Vec<(&str, &TrackPoint)> {
    let mut rows: Vec<(usize, &str, &TrackPoint)> = tracks
        .tracks
        .iter()
        .enumerate()
        .flat_map(|(k, tr)| tr.points.iter().map(move |p| (k, tr.id.as_str(), p)))
        .collect();
    rows.sort_by(|a, b| a.2.t.total_cmp(&b.2.t).then(a.0.cmp(&b.0)));
    rows.into_iter().map(|(_, id, p)| (id, p)).collect()
}

/// Quotes a CSV field when it needs it.
pub fn csv_field(s: &str) -> std::borrow::Cow<'_, str> {
    if s.contains([',', '"', '\n', '\r']) || s.trim() != s {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<TrackInput, TrackParseError> {
        parse_tracks(text.as_bytes(), ParseLimits::default())
    }

    fn labeled(text: &str) -> Tracks {
        match parse(text) {
            Ok(TrackInput::Labeled(t)) => t,
            other => panic!("expected labeled tracks, got {other:?}"),
        }
    }

    #[test]
    fn columns_in_any_order_rows_in_any_order_extra_columns_ignored() {
        let t = labeled(
            "z,quality,id,y,x,t\n0.5,9,b,2,1,1.0\n0.5,9,a,0,0,1.0\n0.6,9,a,0,0,0.5\n\n0.7,9,10,1,1,0\n",
        );
        let ids: Vec<&str> = t.tracks.iter().map(|t| t.id.as_str()).collect();
        assert_eq!(ids, ["10", "a", "b"]);
        let a = t.get("a").unwrap();
        assert_eq!(a.points.len(), 2);
        assert_eq!(
            a.points[0],
            TrackPoint {
                t: 0.5,
                x: 0.0,
                y: 0.0,
                z: 0.6
            }
        );
        assert_eq!(t.get("b").unwrap().points[0].x, 1.0);
        assert_eq!(t.point_count(), 4);
        assert_eq!(t.time_span(), Some((0.0, 1.0)));
    }

    #[test]
    fn header_names_are_case_and_space_insensitive_and_bom_is_skipped() {
        let t = labeled("\u{feff} T , ID ,X,Y,Z\n0,1,0,0,0\n");
        assert_eq!(t.tracks[0].id, "1");
    }

    #[test]
    fn no_id_column_or_all_empty_ids_mean_unlabeled() {
        for text in [
            "t,x,y,z\n1,0,0,0\n0,1,1,1\n",
            "t,id,x,y,z\n1,,0,0,0\n0,,1,1,1\n",
        ] {
            match parse(text).unwrap() {
                TrackInput::Unlabeled(d) => {
                    assert_eq!(d.points.len(), 2);
                    assert_eq!(d.points[0].t, 0.0, "sorted by time");
                }
                other => panic!("{other:?}"),
            }
        }
    }

    fn check_err(text: &str, expected: &str) {
        let err = parse(text).expect_err(text);
        assert_eq!(err.to_string(), expected, "{text:?}");
    }

    #[test]
    fn errors_name_the_line_and_field() {
        check_err("", "the track stream is empty");
        check_err("  \n", "the track stream is empty");
        check_err("t,id,x,y,z\n", "the track stream has no data rows");
        check_err(
            "0,1,0,0,0\n",
            "line 1: missing header: expected column names such as t,id,x,y,z, found \"0,1,0,0,0\"",
        );
        check_err(
            "t,id,x,y\n0,1,0,0\n",
            "line 1: missing column \"z\" (columns: t,id,x,y)",
        );
        check_err(
            "t,x,x,y,z\n",
            "line 1: column \"x\" appears twice in the header",
        );
        check_err(
            "t,id,x,y,z\n0,1,0,0,0\n1,1,abc,0,0\n",
            "line 3, field \"x\": \"abc\" is not a number",
        );
        check_err(
            "t,id,x,y,z\n0,1,0,0,NaN\n",
            "line 2, field \"z\": \"NaN\" is not finite",
        );
        check_err(
            "t,id,x,y,z\n0,1,0,inf,0\n",
            "line 2, field \"y\": \"inf\" is not finite",
        );
        check_err(
            "t,id,x,y,z\n0,1,0,0\n",
            "line 2: 4 fields, but the header has 5",
        );
        check_err(
            "t,id,x,y,z\n0,1,0,0,0\n1,,0,0,0\n",
            "line 3, field \"id\": empty, but line 2 has an id; either every row carries an id or none does",
        );
        check_err(
            "t,id,x,y,z\n0,,0,0,0\n1,7,0,0,0\n",
            "line 2, field \"id\": empty, but line 3 has an id; either every row carries an id or none does",
        );
        check_err(
            "t,id,x,y,z\n0.5,1,0,0,0\n0,2,0,0,0\n0.5,1,1,0,0\n",
            "line 4: drone \"1\" already has a point at t = 0.5 (line 2)",
        );
        check_err(
            "t,id,x,y,z\n0,\"1,0,0,0\n",
            "line 2: 2 fields, but the header has 5",
        );
    }

    #[test]
    fn caps_on_rows_and_drones() {
        let limits = ParseLimits {
            max_rows: 2,
            max_drones: 10,
            ..ParseLimits::default()
        };
        let err =
            parse_tracks(b"t,id,x,y,z\n0,1,0,0,0\n1,1,0,0,0\n2,1,0,0,0\n", limits).unwrap_err();
        assert_eq!(err, TrackParseError::TooManyRows { limit: 2, line: 4 });
        let limits = ParseLimits {
            max_rows: 100,
            max_drones: 2,
            ..ParseLimits::default()
        };
        let err = parse_tracks(
            b"t,id,x,y,z\n0,1,0,0,0\n0,2,0,0,0\n1,2,0,0,0\n0,3,0,0,0\n",
            limits,
        )
        .unwrap_err();
        assert_eq!(err, TrackParseError::TooManyDrones { limit: 2, line: 5 });
    }

    #[test]
    fn wide_headers_are_refused_in_linear_time_and_echoes_are_cut_short() {
        // 200 000 distinct column names: refused by count, not compared pairwise.
        let mut wide: Vec<u8> = (0..200_000)
            .map(|i| format!("c{i}"))
            .collect::<Vec<_>>()
            .join(",")
            .into_bytes();
        wide.extend_from_slice(b"\n0\n");
        let err = parse_tracks(&wide, ParseLimits::default()).unwrap_err();
        assert_eq!(
            err,
            TrackParseError::TooManyColumns {
                line: 1,
                found: 200_000,
                limit: 256
            }
        );
        let keys: String = (0..1000).map(|i| format!("\"k{i}\":1,")).collect();
        let json = format!("{{{keys}\"t\":0,\"id\":1,\"x\":0,\"y\":0,\"z\":0}}\n");
        let err = parse_tracks(json.as_bytes(), ParseLimits::default()).unwrap_err();
        assert!(
            matches!(err, TrackParseError::TooManyColumns { found: 1005, .. }),
            "{err}"
        );
        // Under the cap, a duplicate is still found (by a set, once per name).
        let mut header: Vec<String> = (0..250).map(|i| format!("c{i}")).collect();
        header.push("c7".into());
        let text = format!("{},t,id,x,y,z\n", header.join(","));
        let err = parse_tracks(text.as_bytes(), ParseLimits::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "line 1: column \"c7\" appears twice in the header"
        );
        // A 1 MB field is named, not repeated whole.
        let long = "9".repeat(1 << 20);
        let text = format!("t,id,x,y,z\n0,a,{long}x,0,0\n");
        let message = parse_tracks(text.as_bytes(), ParseLimits::default())
            .unwrap_err()
            .to_string();
        assert!(
            message.starts_with("line 2, field \"x\": \"999"),
            "{message:.200}"
        );
        assert!(
            message.len() < 300 && message.contains("1048577 bytes in all"),
            "{message}"
        );
        let header = format!("{},x,y,z\n0,0,0\n", "q".repeat(1 << 20));
        let message = parse_tracks(header.as_bytes(), ParseLimits::default())
            .unwrap_err()
            .to_string();
        assert!(message.len() < 300, "{message}");
    }

    #[test]
    fn ndjson_is_accepted_with_string_or_integer_ids() {
        let t = labeled(
            "{\"t\":0.5,\"id\":\"a\",\"x\":1,\"y\":2,\"z\":3}\n\n{\"id\":7,\"t\":0,\"x\":0,\"y\":0,\"z\":0,\"extra\":true}\n",
        );
        assert_eq!(t.tracks.len(), 2);
        assert_eq!(t.tracks[0].id, "7");
        assert_eq!(
            t.get("a").unwrap().points[0],
            TrackPoint {
                t: 0.5,
                x: 1.0,
                y: 2.0,
                z: 3.0
            }
        );
        match parse(
            "{\"t\":0,\"x\":0,\"y\":0,\"z\":0}\n{\"t\":1,\"id\":null,\"x\":0,\"y\":0,\"z\":0}\n",
        )
        .unwrap()
        {
            TrackInput::Unlabeled(d) => assert_eq!(d.points.len(), 2),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn ndjson_errors_name_the_line_and_field() {
        check_err(
            "{\"t\":0,\"id\":1,\"x\":0,\"y\":0,\"z\":0}\n{\"t\":0,\"id\":1,\"x\":\"a\",\"y\":0,\"z\":0}\n",
            "line 2, field \"x\": \"a\" is not a number",
        );
        check_err(
            "{\"t\":0,\"id\":1,\"x\":0,\"y\":0}\n",
            "line 1: missing column \"z\" (columns: id,t,x,y)",
        );
        check_err(
            "{\"t\":0,\"id\":1.5,\"x\":0,\"y\":0,\"z\":0}\n",
            "line 1, field \"id\": 1.5 is not a string or an integer",
        );
        let err = parse("{\"t\":0,\"id\":1,\"x\":0,\"y\":0,\"z\":0}\n{\"t\":1,\n").unwrap_err();
        assert!(
            matches!(err, TrackParseError::Json { line: 2, .. }),
            "{err}"
        );
        let err = parse("{\"t\":0,\"id\":1,\"x\":0,\"y\":0,\"z\":0}\n[1,2]\n").unwrap_err();
        assert!(
            matches!(err, TrackParseError::Json { line: 2, .. }),
            "{err}"
        );
    }

    #[test]
    fn exports_neutralise_formulas_and_keep_numbers() {
        for (label, shown) in [
            ("=HYPERLINK(\"http://x\")", "'=HYPERLINK(\"http://x\")"),
            ("+1+2", "'+1+2"),
            ("@SUM(A1)", "'@SUM(A1)"),
            ("-A1", "'-A1"),
            ("\tx", "'\tx"),
            ("-3", "-3"),
            ("drone-7", "drone-7"),
            ("12", "12"),
        ] {
            assert_eq!(spreadsheet_safe(label), shown);
        }
        let tracks = labeled("t,id,x,y,z\n0,\"=1+1,2\",0,0,0\n0,-4,0,0,0\n");
        let csv = tracks_to_export_csv(&tracks);
        assert!(
            csv.contains("\n0.0,\"'=1+1,2\",") && csv.contains("\n0.0,-4,"),
            "{csv}"
        );
        // The interchange writer stays exact.
        assert_eq!(labeled(&tracks_to_csv(&tracks)), tracks);
    }

    #[test]
    fn writers_round_trip() {
        let tracks = labeled("t,id,x,y,z\n0,b,1.25,2,3\n0,\"a,1\",0,0,0.5\n0.1,b,1.5,2,3\n");
        let csv = tracks_to_csv(&tracks);
        assert_eq!(labeled(&csv), tracks);
        assert_eq!(labeled(&tracks_to_ndjson(&tracks)), tracks);
        assert!(
            csv.starts_with("t,id,x,y,z\n0.0,\"a,1\",0.0,0.0,0.5\n"),
            "{csv}"
        );
        let det = Detections {
            points: vec![TrackPoint {
                t: 0.0,
                x: 1.0,
                y: 2.0,
                z: 3.0,
            }],
        };
        for text in [detections_to_csv(&det), detections_to_ndjson(&det)] {
            assert_eq!(parse(&text).unwrap(), TrackInput::Unlabeled(det.clone()));
        }
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..300)) {
            let _ = parse_tracks(&bytes, ParseLimits::default());
        }

        #[test]
        fn arbitrary_text_rows_never_panic(body in "[0-9a-z,.\"{}:\n -]{0,200}") {
            let _ = parse_tracks(format!("t,id,x,y,z\n{body}").as_bytes(), ParseLimits::default());
            let _ = parse_tracks(format!("{{{body}").as_bytes(), ParseLimits::default());
        }

        #[test]
        fn written_numbers_read_back_exactly(
            values in proptest::collection::vec(
                (proptest::num::f64::NORMAL | proptest::num::f64::SUBNORMAL | proptest::num::f64::ZERO, -1e9f64..1e9),
                1..20,
            ),
        ) {
            let tracks = Tracks {
                tracks: vec![Track {
                    id: "d \"1\", x".into(),
                    points: values
                        .iter()
                        .enumerate()
                        .map(|(k, &(v, w))| TrackPoint { t: k as f64 + w.fract().abs(), x: v, y: w, z: -v })
                        .collect(),
                }],
            };
            proptest::prop_assert_eq!(&labeled(&tracks_to_csv(&tracks)), &tracks);
            proptest::prop_assert_eq!(&labeled(&tracks_to_ndjson(&tracks)), &tracks);
        }

        #[test]
        fn shuffled_rows_parse_to_the_same_tracks(
            points in proptest::collection::vec((0u32..50, 0u8..4, -100i32..100), 1..60),
            seed in 0u64..1000,
        ) {
            let mut seen = std::collections::BTreeSet::new();
            let mut rows: Vec<String> = points
                .iter()
                .filter(|(t, id, _)| seen.insert((*t, *id)))
                .map(|(t, id, x)| format!("{},{},{},0,1", f64::from(*t) * 0.1, id, x))
                .collect();
            let forward = labeled(&format!("t,id,x,y,z\n{}\n", rows.join("\n")));
            // A deterministic shuffle.
            let n = rows.len();
            for i in 0..n {
                let j = (seed as usize).wrapping_mul(31).wrapping_add(i * 17) % n;
                rows.swap(i, j);
            }
            let shuffled = labeled(&format!("t,id,x,y,z\n{}\n", rows.join("\n")));
            proptest::prop_assert_eq!(forward, shuffled);
        }
    }
}
