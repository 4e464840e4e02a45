//! The track-stream reader: bytes to rows at memory speed, with the errors of a careful one.
//!
//! The body is cut at line ends into chunks read side by side, one per core. Each chunk splits
//! its own lines, parses numbers with an exact parser (`fast-float2`) straight from the bytes,
//! and keeps each label once, as a slice of the input. The chunks are then merged in file order
//! through one [`Collector`], which applies the rules that need the whole stream (caps, all-or-
//! none labels, duplicate samples), so a stream gives the same tracks and the same first error
//! however it was cut.
//!
//! CSV with no quote character and no lone carriage return is split here, on commas and line
//! feeds. Any other CSV goes through the `csv` crate, in one chunk, into the same row checks.
//! An NDJSON line of plain keys, numbers, null and strings without escapes is scanned here; any
//! other line goes through `serde_json`, whose answer (a row, or its error) is the reference.

use std::borrow::Cow;
use std::collections::HashMap;

use super::{
    Detections, NUMERIC, ParseLimits, Track, TrackInput, TrackParseError, TrackPoint, Tracks,
    listed, shown,
};
use crate::topology::cmp_labels;

/// Fewest bytes worth a chunk of their own (and a thread): below this a stream is read in one.
const CHUNK_MIN_BYTES: usize = 1 << 20;

/// How the body may be cut: into at most `parts` chunks of at least `min_bytes` each.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Split {
    /// Most chunks.
    pub parts: usize,
    /// Fewest bytes in a chunk.
    pub min_bytes: usize,
}

impl Split {
    /// One chunk per core, of at least [`CHUNK_MIN_BYTES`].
    pub(crate) fn cores() -> Split {
        Split {
            parts: crate::par::cores(),
            min_bytes: CHUNK_MIN_BYTES,
        }
    }

    /// `body` cut after line feeds into chunks, each with the line number of its first line
    /// (`first_line` for the first).
    fn cut(self, body: &[u8], first_line: usize) -> Vec<(&[u8], usize)> {
        let parts = self.parts.min(body.len() / self.min_bytes.max(1)).max(1);
        let mut chunks = Vec::with_capacity(parts);
        let (mut start, mut line) = (0, first_line);
        for k in 1..=parts {
            let end = if k == parts {
                body.len()
            } else {
                let aim = (body.len() * k / parts).max(start);
                memchr::memchr(b'\n', &body[aim..]).map_or(body.len(), |i| aim + i + 1)
            };
            if end > start {
                chunks.push((&body[start..end], line));
                line += memchr::memchr_iter(b'\n', &body[start..end]).count();
                start = end;
            }
        }
        chunks
    }
}

/// The points of one label in a chunk, in file order, with their lines.
#[derive(Default)]
struct Group {
    points: Vec<TrackPoint>,
    lines: Vec<usize>,
}

impl Group {
    fn push(&mut self, point: TrackPoint, line: usize) {
        self.points.push(point);
        self.lines.push(line);
    }
}

/// The rows of one chunk, grouped by label in the order labels first appear, and the first
/// error in the chunk (every row before it is kept).
struct Chunk<'a> {
    labels: Vec<Cow<'a, str>>,
    index: HashMap<Cow<'a, str>, usize>,
    /// The label the next row most likely carries: rows of a swarm cycle through its drones.
    next: usize,
    groups: Vec<Group>,
    unlabeled: Group,
    rows: usize,
    error: Option<TrackParseError>,
    limits: ParseLimits,
}

impl<'a> Chunk<'a> {
    fn new(limits: ParseLimits) -> Self {
        Chunk {
            labels: Vec::new(),
            index: HashMap::new(),
            next: 0,
            groups: Vec::new(),
            unlabeled: Group::default(),
            rows: 0,
            error: None,
            limits,
        }
    }

    /// Keeps a row; `false` when the chunk has seen enough to be refused whole (more rows or
    /// labels than the caps), so reading it further is wasted.
    fn push(&mut self, line: usize, label: Option<Cow<'a, str>>, point: TrackPoint) -> bool {
        self.rows += 1;
        match label {
            None => self.unlabeled.push(point, line),
            Some(name) => {
                let k = if self.labels.get(self.next).is_some_and(|l| *l == name) {
                    self.next
                } else if let Some(&k) = self.index.get(name.as_ref()) {
                    k
                } else {
                    self.labels.push(name.clone());
                    self.index.insert(name, self.groups.len());
                    self.groups.push(Group::default());
                    self.groups.len() - 1
                };
                self.groups[k].push(point, line);
                self.next = if k + 1 < self.labels.len() { k + 1 } else { 0 };
            }
        }
        self.rows <= self.limits.max_rows && self.labels.len() <= self.limits.max_drones
    }

    fn fail(mut self, error: TrackParseError) -> Self {
        self.error = Some(error);
        self
    }

    /// The first line with a labeled row, and with an unlabeled one.
    fn first_lines(&self) -> (Option<usize>, Option<usize>) {
        let labeled = self.groups.iter().filter_map(|g| g.lines.first()).min();
        (labeled.copied(), self.unlabeled.lines.first().copied())
    }

    /// The line of the chunk's `k`-th row (0-based), all labels together.
    fn line_of_row(&self, k: usize) -> Option<usize> {
        let mut lines: Vec<usize> = self
            .groups
            .iter()
            .chain([&self.unlabeled])
            .flat_map(|g| g.lines.iter().copied())
            .collect();
        lines.sort_unstable();
        lines.get(k).copied()
    }
}

/// The rules both encodings share, over the whole stream in file order: caps, all-or-none
/// labels, duplicate samples, grouping by drone. The checks a row-by-row reader makes are made
/// per chunk, from each chunk's first lines, so that the first error is the one it would find.
struct Collector {
    limits: ParseLimits,
    rows: usize,
    first_labeled: Option<usize>,
    first_unlabeled: Option<usize>,
    names: Vec<String>,
    index: HashMap<String, usize>,
    /// Per drone, its groups from each chunk in file order.
    labeled: Vec<Vec<Group>>,
    unlabeled: Vec<TrackPoint>,
}

impl Collector {
    fn new(limits: ParseLimits) -> Self {
        Collector {
            limits,
            rows: 0,
            first_labeled: None,
            first_unlabeled: None,
            names: Vec::new(),
            index: HashMap::new(),
            labeled: Vec::new(),
            unlabeled: Vec::new(),
        }
    }

    /// Takes a chunk's rows, or the first error a reader going row by row would meet in it.
    fn take(&mut self, chunk: Chunk<'_>) -> Result<(), TrackParseError> {
        // Candidate errors as (line, rank): a row's own syntax error stops it first; then, on
        // one row, the row cap, the all-or-none rule and the drone cap, in that order.
        let mut first: Option<(usize, u8, TrackParseError)> = None;
        let mut consider = |line: usize, rank: u8, error: TrackParseError| {
            if first.as_ref().is_none_or(|f| (line, rank) < (f.0, f.1)) {
                first = Some((line, rank, error));
            }
        };
        if let Some(e) = &chunk.error {
            consider(e.line().unwrap_or(0), 0, e.clone());
        }
        if self.rows + chunk.rows > self.limits.max_rows {
            let k = self.limits.max_rows - self.rows;
            if let Some(line) = chunk.line_of_row(k) {
                let limit = self.limits.max_rows;
                consider(line, 1, TrackParseError::TooManyRows { limit, line });
            }
        }
        let (labeled, unlabeled) = chunk.first_lines();
        let mixed = match (self.first_labeled, self.first_unlabeled, labeled, unlabeled) {
            (_, Some(u), Some(l), _) => Some((l, u, l)),
            (Some(l), _, _, Some(u)) => Some((l, u, u)),
            (None, None, Some(l), Some(u)) => Some((l, u, l.max(u))),
            _ => None,
        };
        if let Some((labeled_line, unlabeled_line, at)) = mixed {
            let error = TrackParseError::MixedIds {
                labeled_line,
                unlabeled_line,
            };
            consider(at, 2, error);
        }
        let room = self.limits.max_drones.saturating_sub(self.names.len());
        let mut new: Vec<usize> = (0..chunk.labels.len())
            .filter(|&k| !self.index.contains_key(chunk.labels[k].as_ref()))
            .map(|k| chunk.groups[k].lines[0])
            .collect();
        if new.len() > room {
            new.sort_unstable();
            let line = new[room];
            let limit = self.limits.max_drones;
            consider(line, 3, TrackParseError::TooManyDrones { limit, line });
        }
        if let Some((_, _, error)) = first {
            return Err(error);
        }
        self.rows += chunk.rows;
        self.first_labeled = self.first_labeled.or(labeled);
        self.first_unlabeled = self.first_unlabeled.or(unlabeled);
        for (name, group) in chunk.labels.into_iter().zip(chunk.groups) {
            let drone = match self.index.get(name.as_ref()) {
                Some(&d) => d,
                None => {
                    self.names.push(name.to_string());
                    self.index.insert(name.into_owned(), self.labeled.len());
                    self.labeled.push(Vec::new());
                    self.labeled.len() - 1
                }
            };
            self.labeled[drone].push(group);
        }
        self.unlabeled.extend(chunk.unlabeled.points);
        Ok(())
    }

    fn finish(self) -> Result<TrackInput, TrackParseError> {
        if self.rows == 0 {
            return Err(TrackParseError::NoRows);
        }
        if self.first_unlabeled.is_some() {
            let mut points = self.unlabeled;
            points.sort_by(|a, b| a.t.total_cmp(&b.t));
            return Ok(TrackInput::Unlabeled(Detections { points }));
        }
        let mut tracks = self
            .names
            .into_iter()
            .zip(self.labeled)
            .map(|(id, groups)| track_of(id, groups))
            .collect::<Result<Vec<Track>, _>>()?;
        tracks.sort_by(|a, b| cmp_labels(&a.id, &b.id));
        Ok(TrackInput::Labeled(Tracks { tracks }))
    }
}

/// One drone's track from its groups in file order: sorted by time (rows at one time keep
/// their file order), refused if two rows share a time.
fn track_of(id: String, groups: Vec<Group>) -> Result<Track, TrackParseError> {
    // The first group's buffers grow to hold the others (in place, where the allocator can).
    let mut groups = groups.into_iter();
    let mut all = groups.next().unwrap_or_default();
    for mut g in groups {
        all.points.append(&mut g.points);
        all.lines.append(&mut g.lines);
    }
    let Group { mut points, lines } = all;
    if !points.is_sorted_by(|a, b| a.t < b.t) {
        let mut rows: Vec<(TrackPoint, usize)> = points.into_iter().zip(lines).collect();
        rows.sort_by(|a, b| a.0.t.total_cmp(&b.0.t));
        if let Some(w) = rows.windows(2).find(|w| w[0].0.t == w[1].0.t) {
            return Err(TrackParseError::DuplicateSample {
                drone: id,
                t: w[1].0.t,
                first_line: w[0].1,
                line: w[1].1,
            });
        }
        points = rows.into_iter().map(|(p, _)| p).collect();
    }
    Ok(Track { id, points })
}

/// Merges chunks in file order.
fn collect<'a>(
    chunks: impl IntoIterator<Item = Chunk<'a>>,
    limits: ParseLimits,
) -> Result<TrackInput, TrackParseError> {
    let mut all = Collector::new(limits);
    for chunk in chunks {
        all.take(chunk)?;
    }
    all.finish()
}

/// Parses a finite number from a field's bytes, naming the line and field when it is not one.
pub(crate) fn number(
    bytes: &[u8],
    line: usize,
    field: &'static str,
) -> Result<f64, TrackParseError> {
    match fast_float2::parse::<f64, _>(bytes) {
        Ok(v) if v.is_finite() => Ok(v),
        parsed => {
            let text = std::str::from_utf8(bytes).map_err(|_| TrackParseError::NotUtf8 { line })?;
            let value = shown(text);
            Err(match parsed {
                Ok(_) => TrackParseError::NotFinite { line, field, value },
                Err(_) => TrackParseError::NotANumber { line, field, value },
            })
        }
    }
}

// ---- CSV ----

/// Where the needed columns are.
#[derive(Debug, Clone, Copy)]
struct Layout {
    columns: usize,
    numeric: [usize; 4],
    id: Option<usize>,
}

/// Parses CSV with a header row; `body` is not blank.
pub(crate) fn parse_csv(
    body: &[u8],
    limits: ParseLimits,
    split: Split,
) -> Result<TrackInput, TrackParseError> {
    if !plain_csv(body) {
        return parse_csv_quoted(body, limits);
    }
    // Leading blank lines are skipped, as a CSV reader does.
    let mut line = 1;
    let mut rest = body;
    let header = loop {
        let text = next_line(&mut rest);
        // A CSV reader skips empty lines (not those of spaces).
        if !matches!(text, b"" | b"\r") || rest.is_empty() {
            break text;
        }
        line += 1;
    };
    let header_line = line;
    let fields: Vec<&[u8]> = header
        .split(|&b| b == b',')
        .map(<[u8]>::trim_ascii)
        .collect();
    let layout = header_layout(&fields, header_line, limits)?;
    let chunks = split.cut(rest, header_line + 1);
    let read = crate::par::map(&chunks, |&(bytes, first)| {
        plain_rows(bytes, first, layout, limits)
    });
    collect(read, limits)
}

/// The line at the start of `rest` (without its line feed), and `rest` moved past it.
fn next_line<'a>(rest: &mut &'a [u8]) -> &'a [u8] {
    let (line, after) = match memchr::memchr(b'\n', rest) {
        Some(i) => (&rest[..i], &rest[i + 1..]),
        None => (*rest, &rest[rest.len()..]),
    };
    *rest = after;
    line
}

/// Whether the plain splitter reads `body` as a CSV reader would: no quote character, and no
/// carriage return that does not end a line.
fn plain_csv(body: &[u8]) -> bool {
    memchr::memchr(b'"', body).is_none()
        && memchr::memchr_iter(b'\r', body).all(|i| body.get(i + 1).is_none_or(|&b| b == b'\n'))
}

/// The header's columns: names are trimmed and matched without case.
fn header_layout(
    fields: &[&[u8]],
    line: usize,
    limits: ParseLimits,
) -> Result<Layout, TrackParseError> {
    if fields.len() > limits.max_columns {
        return Err(TrackParseError::TooManyColumns {
            line,
            found: fields.len(),
            limit: limits.max_columns,
        });
    }
    let names: Vec<String> = fields
        .iter()
        .map(|f| {
            std::str::from_utf8(f)
                .map(|s| s.trim().to_ascii_lowercase())
                .map_err(|_| TrackParseError::NotUtf8 { line })
        })
        .collect::<Result<_, _>>()?;
    if names.iter().all(|n| n.parse::<f64>().is_ok()) {
        return Err(TrackParseError::MissingHeader {
            found: listed(names.iter().map(String::as_str)),
        });
    }
    let mut seen = std::collections::HashSet::with_capacity(names.len());
    for n in &names {
        if !n.is_empty() && !seen.insert(n.as_str()) {
            return Err(TrackParseError::DuplicateColumn { column: shown(n) });
        }
    }
    let column = |name: &str| names.iter().position(|n| n == name);
    let mut numeric = [0usize; 4];
    for (slot, name) in numeric.iter_mut().zip(NUMERIC) {
        *slot = column(name).ok_or_else(|| TrackParseError::MissingColumn {
            line,
            column: name,
            found: listed(names.iter().map(String::as_str)),
        })?;
    }
    Ok(Layout {
        columns: names.len(),
        numeric,
        id: column("id"),
    })
}

/// The point and label of one CSV row whose (trimmed) fields are `field(0..columns)`.
fn csv_row<'a>(
    field: impl Fn(usize) -> &'a [u8],
    line: usize,
    layout: Layout,
) -> Result<(TrackPoint, Option<&'a str>), TrackParseError> {
    let mut values = [0.0f64; 4];
    for ((value, &col), name) in values.iter_mut().zip(&layout.numeric).zip(NUMERIC) {
        *value = number(field(col), line, name)?;
    }
    let label = match layout.id {
        Some(c) => {
            Some(std::str::from_utf8(field(c)).map_err(|_| TrackParseError::NotUtf8 { line })?)
                .filter(|s| !s.is_empty())
        }
        None => None,
    };
    let [t, x, y, z] = values;
    Ok((TrackPoint { t, x, y, z }, label))
}

/// The rows of a chunk of plain CSV whose first line is `line`.
fn plain_rows(bytes: &[u8], mut line: usize, layout: Layout, limits: ParseLimits) -> Chunk<'_> {
    // Per column, where its field goes: the four numbers, then the id; other columns are
    // only counted.
    let mut slot = vec![SKIP; layout.columns + 1];
    for (k, &c) in layout.numeric.iter().enumerate() {
        slot[c] = k;
    }
    if let Some(c) = layout.id {
        slot[c] = 4;
    }
    let mut chunk = Chunk::new(limits);
    let mut rest = bytes;
    while !rest.is_empty() {
        let text = next_line(&mut rest);
        if let Some((point, label)) = quick_row(text, &slot) {
            if !chunk.push(line, label.map(Cow::Borrowed), point) {
                return chunk;
            }
            line += 1;
            continue;
        }
        // Each kept field's byte range in the line.
        let mut picked = [(0, 0); 5];
        let (mut count, mut start) = (0, 0);
        let mut keep = |count: usize, range: (usize, usize)| {
            if let Some(&k) = slot.get(count).filter(|&&k| k != SKIP) {
                picked[k] = range;
            }
        };
        for comma in memchr::memchr_iter(b',', text) {
            keep(count, (start, comma));
            (count, start) = (count + 1, comma + 1);
        }
        keep(count, (start, text.len()));
        let fields = count + 1;
        if fields == 1 && text.trim_ascii().is_empty() {
            line += 1;
            continue; // a blank line
        }
        if fields != layout.columns {
            return chunk.fail(TrackParseError::FieldCount {
                line,
                expected: layout.columns,
                found: fields,
            });
        }
        let field = |i: usize| {
            let (a, b) = picked[slot[i]];
            text[a..b].trim_ascii()
        };
        match csv_row(field, line, layout) {
            Ok((point, label)) => {
                if !chunk.push(line, label.map(Cow::Borrowed), point) {
                    return chunk;
                }
            }
            Err(e) => return chunk.fail(e),
        }
        line += 1;
    }
    chunk
}

/// A field's slot in [`plain_rows`] for a column that is only counted.
const SKIP: usize = usize::MAX;

/// A well-formed row in one pass: each number parsed where its field starts, the other fields
/// stepped over. `None` for anything else (a blank line, a bad or missing field, a label that
/// is not UTF-8), which the field-by-field path then reads, with its error.
fn quick_row<'a>(text: &'a [u8], slot: &[usize]) -> Option<(TrackPoint, Option<&'a str>)> {
    let columns = slot.len() - 1;
    let mut values = [0.0f64; 4];
    let mut label: &[u8] = &[];
    let mut i = 0;
    let skip_space = |i: &mut usize| {
        while text.get(*i).is_some_and(u8::is_ascii_whitespace) {
            *i += 1;
        }
    };
    for (col, &k) in slot[..columns].iter().enumerate() {
        skip_space(&mut i);
        if k < 4 {
            let (v, used) = fast_float2::parse_partial::<f64, _>(&text[i..]).ok()?;
            if used == 0 || !v.is_finite() {
                return None;
            }
            values[k] = v;
            i += used;
        } else {
            let start = i;
            i += memchr::memchr(b',', &text[i..]).unwrap_or(text.len() - i);
            if k == 4 {
                label = text[start..i].trim_ascii();
            }
        }
        skip_space(&mut i);
        if col + 1 < columns {
            if text.get(i) != Some(&b',') {
                return None;
            }
            i += 1;
        } else if i != text.len() {
            return None;
        }
    }
    let label = std::str::from_utf8(label).ok()?;
    let [t, x, y, z] = values;
    Some((
        TrackPoint { t, x, y, z },
        Some(label).filter(|l| !l.is_empty()),
    ))
}

/// CSV with quotes (or lone carriage returns), through the `csv` crate, in one chunk.
fn parse_csv_quoted(body: &[u8], limits: ParseLimits) -> Result<TrackInput, TrackParseError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(body);
    let mut records = reader.byte_records();
    let mut lines = LineAt::new(body);
    let csv_error = |e: csv::Error, lines: &mut LineAt<'_>| TrackParseError::Csv {
        line: e.position().map_or(0, |p| lines.at(p.byte())),
        message: e.to_string(),
    };
    let header = match records.next() {
        Some(r) => r.map_err(|e| csv_error(e, &mut lines))?,
        None => return Err(TrackParseError::Empty),
    };
    let line = header.position().map_or(1, |p| lines.at(p.byte()));
    let fields: Vec<&[u8]> = header.iter().collect();
    let layout = header_layout(&fields, line, limits)?;
    let mut chunk = Chunk::new(limits);
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) => return collect([chunk.fail(csv_error(e, &mut lines))], limits),
        };
        let line = record.position().map_or(0, |p| lines.at(p.byte()));
        if record.len() == 1 && record.get(0).is_some_and(<[u8]>::is_empty) {
            continue; // a blank line
        }
        if record.len() != layout.columns {
            let error = TrackParseError::FieldCount {
                line,
                expected: layout.columns,
                found: record.len(),
            };
            return collect([chunk.fail(error)], limits);
        }
        match csv_row(|i| record.get(i).unwrap_or_default(), line, layout) {
            Ok((point, label)) => {
                if !chunk.push(line, label.map(|l| Cow::Owned(l.to_string())), point) {
                    break;
                }
            }
            Err(e) => return collect([chunk.fail(e)], limits),
        }
    }
    collect([chunk], limits)
}

/// Line numbers (1-based, as an editor counts them) of byte offsets met in increasing order:
/// the `csv` crate's own count leaves out the empty lines it skips.
struct LineAt<'a> {
    body: &'a [u8],
    byte: usize,
    line: usize,
}

impl<'a> LineAt<'a> {
    fn new(body: &'a [u8]) -> Self {
        LineAt {
            body,
            byte: 0,
            line: 1,
        }
    }

    /// The line of the first byte at or after `byte` that is not a line end.
    fn at(&mut self, byte: u64) -> usize {
        let mut to = usize::try_from(byte)
            .unwrap_or(usize::MAX)
            .min(self.body.len());
        while matches!(self.body.get(to), Some(b'\r' | b'\n')) {
            to += 1;
        }
        if to > self.byte {
            self.line += memchr::memchr_iter(b'\n', &self.body[self.byte..to]).count();
            self.byte = to;
        }
        self.line
    }
}

// ---- NDJSON ----

/// Parses NDJSON: one object per non-blank line with keys `t`, `x`, `y`, `z` (numbers) and
/// optionally `id` (string, integer, or null); `body` is not blank.
pub(crate) fn parse_ndjson(
    body: &[u8],
    limits: ParseLimits,
    split: Split,
) -> Result<TrackInput, TrackParseError> {
    let chunks = split.cut(body, 1);
    let read = crate::par::map(&chunks, |&(bytes, first)| ndjson_rows(bytes, first, limits));
    collect(read, limits)
}

/// The rows of a chunk of NDJSON whose first line is `line`.
fn ndjson_rows(bytes: &[u8], mut line: usize, limits: ParseLimits) -> Chunk<'_> {
    let mut chunk = Chunk::new(limits);
    let mut rest = bytes;
    while !rest.is_empty() {
        let raw = next_line(&mut rest);
        let text = match std::str::from_utf8(raw) {
            Ok(t) => t.trim(),
            Err(_) => return chunk.fail(TrackParseError::NotUtf8 { line }),
        };
        if !text.is_empty() {
            let row = match plain_object(text.as_bytes(), limits) {
                Some(row) => Ok(row),
                None => json_row(text, line, limits),
            };
            match row {
                Ok((point, label)) => {
                    if !chunk.push(line, label, point) {
                        return chunk;
                    }
                }
                Err(e) => return chunk.fail(e),
            }
        }
        line += 1;
    }
    chunk
}

/// One NDJSON line through `serde_json`: the reference for what a line means, and its errors.
fn json_row<'a>(
    text: &str,
    line: usize,
    limits: ParseLimits,
) -> Result<(TrackPoint, Option<Cow<'a, str>>), TrackParseError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| TrackParseError::Json {
            line,
            message: format!("not valid JSON: {e}"),
        })?;
    let serde_json::Value::Object(map) = value else {
        return Err(TrackParseError::Json {
            line,
            message: "expected a JSON object with keys t, id, x, y, z".into(),
        });
    };
    if map.len() > limits.max_columns {
        return Err(TrackParseError::TooManyColumns {
            line,
            found: map.len(),
            limit: limits.max_columns,
        });
    }
    let mut values = [0.0f64; 4];
    for (value, name) in values.iter_mut().zip(NUMERIC) {
        *value = match map.get(name) {
            Some(serde_json::Value::Number(n)) => {
                n.as_f64().ok_or_else(|| TrackParseError::NotFinite {
                    line,
                    field: name,
                    value: n.to_string(),
                })?
            }
            Some(other) => {
                return Err(TrackParseError::NotANumber {
                    line,
                    field: name,
                    value: shown(&match other {
                        serde_json::Value::String(s) => s.clone(),
                        v => v.to_string(),
                    }),
                });
            }
            None => {
                return Err(TrackParseError::MissingColumn {
                    line,
                    column: name,
                    found: listed(map.keys().map(String::as_str)),
                });
            }
        };
    }
    let label = match map.get("id") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) => Some(s.trim().to_string()).filter(|s| !s.is_empty()),
        Some(serde_json::Value::Number(n)) if n.is_i64() || n.is_u64() => Some(n.to_string()),
        Some(other) => {
            return Err(TrackParseError::BadId {
                line,
                value: shown(&other.to_string()),
            });
        }
    };
    let [t, x, y, z] = values;
    Ok((TrackPoint { t, x, y, z }, label.map(Cow::Owned)))
}

/// A JSON value the plain scanner reads.
#[derive(Clone, Copy)]
enum Plain<'a> {
    /// A number's text, in JSON's grammar.
    Number(&'a [u8]),
    /// A string without escapes or control characters, between its quotes.
    Text(&'a [u8]),
    Null,
}

/// An NDJSON line that is a flat object of plain values with the row's keys once each, as
/// `json_row` would read it; `None` for any other line (which `json_row` then reads).
fn plain_object<'a>(
    line: &'a [u8],
    limits: ParseLimits,
) -> Option<(TrackPoint, Option<Cow<'a, str>>)> {
    let mut s = Scan { b: line, i: 0 };
    s.expect(b'{')?;
    let mut values: [Option<f64>; 4] = [None; 4];
    let mut label: Option<Plain<'a>> = None;
    let mut keys = 0usize;
    if s.peek()? == b'}' {
        return None;
    }
    loop {
        let key = s.text()?;
        s.expect(b':')?;
        let value = s.value()?;
        keys += 1;
        match key {
            b"id" if label.replace(value).is_some() => return None,
            b"id" => {}
            [k @ (b't' | b'x' | b'y' | b'z')] => {
                let slot = &mut values[NUMERIC.iter().position(|n| n.as_bytes()[0] == *k)?];
                let Plain::Number(text) = value else {
                    return None;
                };
                let v: f64 = fast_float2::parse(text)
                    .ok()
                    .filter(|v: &f64| v.is_finite())?;
                if slot.replace(v).is_some() {
                    return None;
                }
            }
            _ => {}
        }
        match s.next()? {
            b',' => {}
            b'}' => break,
            _ => return None,
        }
    }
    if s.peek().is_some() || keys > limits.max_columns {
        return None;
    }
    let [Some(t), Some(x), Some(y), Some(z)] = values else {
        return None;
    };
    let label = match label {
        None | Some(Plain::Null) => None,
        Some(Plain::Text(bytes)) => {
            Some(std::str::from_utf8(bytes).ok()?.trim()).filter(|s| !s.is_empty())
        }
        // An integer as serde_json writes it back: no sign on zero, at most 18 digits.
        Some(Plain::Number(text)) => {
            let digits = text.strip_prefix(b"-").unwrap_or(text);
            let integer = digits.len() <= 18
                && digits.iter().all(u8::is_ascii_digit)
                && (digits[0] != b'0' || text == b"0");
            if !integer {
                return None;
            }
            Some(std::str::from_utf8(text).ok()?)
        }
    };
    Some((TrackPoint { t, x, y, z }, label.map(Cow::Borrowed)))
}

/// A cursor over one line for [`plain_object`]; every method skips whitespace first.
struct Scan<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Scan<'a> {
    fn peek(&mut self) -> Option<u8> {
        while let Some(&c) = self.b.get(self.i) {
            if !matches!(c, b' ' | b'\t' | b'\r' | b'\n') {
                return Some(c);
            }
            self.i += 1;
        }
        None
    }

    fn next(&mut self) -> Option<u8> {
        let c = self.peek()?;
        self.i += 1;
        Some(c)
    }

    fn expect(&mut self, c: u8) -> Option<()> {
        (self.next()? == c).then_some(())
    }

    /// A string without escapes or control characters.
    fn text(&mut self) -> Option<&'a [u8]> {
        self.expect(b'"')?;
        let start = self.i;
        let len = self.b[start..]
            .iter()
            .position(|&c| c == b'"' || c == b'\\' || c < 0x20)?;
        if self.b[start + len] != b'"' {
            return None;
        }
        self.i = start + len + 1;
        Some(&self.b[start..start + len])
    }

    fn value(&mut self) -> Option<Plain<'a>> {
        match self.peek()? {
            b'"' => self.text().map(Plain::Text),
            b'n' => {
                let rest = self.b.get(self.i..self.i + 4)?;
                self.i += 4;
                (rest == b"null").then_some(Plain::Null)
            }
            b'-' | b'0'..=b'9' => {
                let start = self.i;
                let len = self.b[start..]
                    .iter()
                    .position(|c| !matches!(c, b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E'))
                    .unwrap_or(self.b.len() - start);
                self.i = start + len;
                let text = &self.b[start..start + len];
                json_number(text).then_some(Plain::Number(text))
            }
            _ => None,
        }
    }
}

/// Whether `text` is a number in JSON's grammar: `-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?`.
fn json_number(text: &[u8]) -> bool {
    let digits = |s: &[u8]| s.iter().take_while(|c| c.is_ascii_digit()).count();
    let mut s = text.strip_prefix(b"-").unwrap_or(text);
    match s.first() {
        Some(b'0') => s = &s[1..],
        Some(b'1'..=b'9') => s = &s[digits(s)..],
        _ => return false,
    }
    if let Some(rest) = s.strip_prefix(b".") {
        let n = digits(rest);
        if n == 0 {
            return false;
        }
        s = &rest[n..];
    }
    if let Some(rest) = s.strip_prefix(b"e").or_else(|| s.strip_prefix(b"E")) {
        let rest = rest
            .strip_prefix(b"+")
            .or_else(|| rest.strip_prefix(b"-"))
            .unwrap_or(rest);
        let n = digits(rest);
        if n == 0 {
            return false;
        }
        s = &rest[n..];
    }
    s.is_empty()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every chunk as small as a line allows, on four threads.
    const TINY: Split = Split {
        parts: 4,
        min_bytes: 1,
    };
    /// About a line a chunk.
    const LINES: Split = Split {
        parts: 64,
        min_bytes: 1,
    };
    const WHOLE: Split = Split {
        parts: 1,
        min_bytes: 1,
    };

    fn caps(max_rows: usize, max_drones: usize) -> ParseLimits {
        ParseLimits {
            max_rows,
            max_drones,
            ..ParseLimits::default()
        }
    }

    #[test]
    fn a_stream_cut_into_chunks_gives_the_same_tracks_and_the_same_first_error() {
        let rows: String = (0..40)
            .map(|k| format!("{}.5 , d{} ,1e-3,{k},-0\r\n", k / 4, k % 4))
            .collect();
        let csv = format!("\r\nT,ID,X,Y,Z\r\n{rows}\n  \n");
        let whole = parse_csv(csv.as_bytes(), ParseLimits::default(), WHOLE).unwrap();
        assert_eq!(
            parse_csv(csv.as_bytes(), ParseLimits::default(), TINY),
            Ok(whole.clone())
        );
        let TrackInput::Labeled(tracks) = &whole else {
            panic!("{whole:?}")
        };
        assert_eq!(tracks.tracks.len(), 4);
        assert_eq!(tracks.point_count(), 40);
        // The first error in the file wins, whichever chunk finds it, and caps count across
        // chunks.
        let bad = csv.replace("9.5 , d0", "9.5 , d0,");
        for limits in [ParseLimits::default(), caps(20, 10), caps(100, 2)] {
            for text in [&csv, &bad] {
                assert_eq!(
                    parse_csv(text.as_bytes(), limits, TINY),
                    parse_csv(text.as_bytes(), limits, WHOLE),
                );
            }
        }
        assert_eq!(
            parse_csv(csv.as_bytes(), caps(20, 10), TINY),
            Err(TrackParseError::TooManyRows {
                limit: 20,
                line: 23
            })
        );
        assert_eq!(
            parse_csv(csv.as_bytes(), caps(100, 2), TINY),
            Err(TrackParseError::TooManyDrones { limit: 2, line: 5 })
        );
    }

    #[test]
    fn plain_json_lines_read_as_serde_json_reads_them() {
        for line in [
            r#"{"t":0.1,"id":"a","x":1e3,"y":-2.5E-3,"z":0}"#,
            r#"{ "z" : 3 , "y":2,"x":1,"t":0 , "id" : 17 }"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":null,"q":"s"}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":"  b  "}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":-4}"#,
            r#"{"t":0.30000000000000004,"x":123456789.123456789,"y":5e-324,"z":1.7976931348623157e308}"#,
        ] {
            let plain = plain_object(line.as_bytes(), ParseLimits::default());
            assert!(plain.is_some(), "{line}");
            assert_eq!(
                plain.map(Ok),
                Some(json_row(line, 1, ParseLimits::default())),
                "{line}"
            );
        }
        // Lines the scanner leaves to serde_json: escapes, other types, repeats, bad numbers.
        for line in [
            r#"{"t":0,"x":0,"y":0,"z":0,"id":"a\"b"}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":1.5}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":-0}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"id":007}"#,
            r#"{"t":0,"x":0,"y":0,"z":0,"ok":true}"#,
            r#"{"t":0,"x":0,"y":0,"z":[0]}"#,
            r#"{"t":0,"t":1,"x":0,"y":0,"z":0}"#,
            r#"{"t":.5,"x":0,"y":0,"z":0}"#,
            r#"{"t":1e999,"x":0,"y":0,"z":0}"#,
            r#"{"t":0,"x":0,"y":0,"z":0}x"#,
            r#"{"t":0,"x":0,"y":0}"#,
            r#"{}"#,
        ] {
            assert!(
                plain_object(line.as_bytes(), ParseLimits::default()).is_none(),
                "{line}"
            );
        }
    }

    fn same<T: PartialEq + std::fmt::Debug>(
        a: T,
        b: T,
        what: &str,
    ) -> Result<(), proptest::test_runner::TestCaseError> {
        proptest::prop_assert_eq!(a, b, "{}", what);
        Ok(())
    }

    proptest::proptest! {
        #[test]
        fn the_plain_csv_splitter_reads_as_the_csv_reader(
            body in "[0-9a-cefinE+,. \t\r\n-]{0,160}",
            header in proptest::sample::select(vec!["t,id,x,y,z", " t , x ,y,z", "id,z,y,x,t,q", "\n\nt,id,x,y,z"]),
        ) {
            let text = format!("{header}\n{body}");
            let bytes = text.as_bytes();
            if plain_csv(bytes) {
                let plain = parse_csv(bytes, caps(6, 3), TINY);
                same(&plain, &parse_csv_quoted(bytes, caps(6, 3)), &text)?;
                same(&plain, &parse_csv(bytes, caps(6, 3), WHOLE), &text)?;
                same(&plain, &parse_csv(bytes, caps(6, 3), LINES), &text)?;
            }
        }

        #[test]
        fn rows_of_odd_numbers_read_as_the_csv_reader_reads_them(
            rows in proptest::collection::vec(
                proptest::collection::vec(
                    proptest::sample::select(vec![
                        "1", " 2.5 ", "1e3", "-0", "+.5", "1.", "\t7\t", "inf", "NaN", "1e", "abc",
                        "", " 1 2", "0x1", "1.5.2", "9007199254740993", "1e-320", "\x0c3",
                    ]),
                    4,
                ),
                1..8,
            ),
            ids in proptest::collection::vec(proptest::sample::select(vec!["a", " b ", "", "c d", "7"]), 8),
        ) {
            let body: String = rows
                .iter()
                .zip(&ids)
                .map(|(f, id)| format!("{},{id},{},{},{}\n", f[0], f[1], f[2], f[3]))
                .collect();
            let text = format!("t,id,x,y,z\n{body}");
            let bytes = text.as_bytes();
            same(parse_csv(bytes, caps(100, 10), TINY), parse_csv_quoted(bytes, caps(100, 10)), &text)?;
        }

        #[test]
        fn ndjson_cut_into_chunks_reads_as_one(
            lines in proptest::collection::vec(
                (0u8..5, 0u8..3, -50i32..50, proptest::sample::select(vec!["", " ", "\"q\":[1],", "\"id\":\"a\\\"\","])),
                0..12,
            ),
        ) {
            let text: String = lines
                .iter()
                .map(|(t, id, x, extra)| match id {
                    0 => format!("{{{extra}\"t\":{t},\"x\":{x}e-1,\"y\":0,\"z\":1}}\n"),
                    1 => format!("{{\"t\":{t},\"id\":{x},{extra}\"x\":{x}.25,\"y\":0,\"z\":1}}\n"),
                    _ => format!("{{\"t\":{t}, \"id\":\"d{x}\" ,\"x\":0,\"y\":0,\"z\":1{extra}}}\r\n"),
                })
                .collect();
            let whole = parse_ndjson(text.as_bytes(), caps(8, 4), WHOLE);
            same(&parse_ndjson(text.as_bytes(), caps(8, 4), TINY), &whole, &text)?;
            same(&parse_ndjson(text.as_bytes(), caps(8, 4), LINES), &whole, &text)?;
        }
    }
}
