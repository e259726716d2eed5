//! The documents' contract with the program, checked against what the program writes and
//! says, so that the docs cannot drift from it unnoticed:
//!
//! - docs/recording-format.md: every field its "Summary output" section lists (the JSON
//!   example's keys, the backticked names of its bullets) in the summaries `process` and
//!   `simulate` write, with the JSON type the doc gives; and recording.json, frames.csv and
//!   truth.json of a rendered recording against their sections;
//! - README.md's command-line synopsis (and docs/live.md's `plant` synopsis): a value shown
//!   for a flag is that flag's default in `stereoservo <command> --help`;
//! - README.md's configuration table: every table and key it names exists in the
//!   configuration, every `key = value` it gives is the default, and every table of the
//!   configuration has a row;
//! - README.md's figures: docs/figures/*.png are byte for byte what the command their
//!   caption names makes;
//! - docs/live.md's example JSON: what a run writes, consistent with the text around it.
//!
//! The doc is parsed, not copied here: a field added to the doc is checked without a change
//! to this file, and fails until the program writes it (or it is listed, with what it will carry,
//! in `NOT_YET_WRITTEN`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stereoservo"));
    c.current_dir(ROOT);
    c
}

fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("the binary runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed ({:?}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn doc(rel: &str) -> String {
    std::fs::read_to_string(Path::new(ROOT).join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

// ---------------------------------------------------------------------------------------
// Markdown, as these docs write it.

/// The text under the heading whose title is `title` (any level), up to the next heading
/// of the same or a higher level. Headings inside fenced blocks do not count.
fn section<'a>(text: &'a str, title: &str) -> &'a str {
    let mut offset = 0;
    let mut fenced = false;
    let mut start: Option<(usize, usize)> = None; // (byte offset of the body, level)
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim_end();
        if trimmed.starts_with("```") {
            fenced = !fenced;
        }
        let level = trimmed.chars().take_while(|&c| c == '#').count();
        let is_heading = !fenced && level > 0 && trimmed[level..].starts_with(' ');
        if is_heading {
            match start {
                Some((body, l)) if level <= l => return &text[body..offset],
                None if trimmed[level..].trim() == title => start = Some((offset + line.len(), level)),
                _ => {}
            }
        }
        offset += line.len();
    }
    match start {
        Some((body, _)) => &text[body..],
        None => panic!("no section {title:?}"),
    }
}

/// The contents of the fenced blocks of `text` whose info string is `lang` ("" for none).
fn fenced_blocks(text: &str, lang: &str) -> Vec<String> {
    let mut blocks = Vec::new();
    let mut current: Option<(String, String)> = None;
    for line in text.lines() {
        let trimmed = line.trim_start();
        match &mut current {
            None if trimmed.starts_with("```") => current = Some((trimmed[3..].trim().to_string(), String::new())),
            Some((info, body)) if trimmed.starts_with("```") => {
                if info == lang {
                    blocks.push(std::mem::take(body));
                }
                current = None;
            }
            Some((_, body)) => {
                body.push_str(line);
                body.push('\n');
            }
            None => {}
        }
    }
    blocks
}

/// The bullets of `text` (outside fenced blocks), each with its continuation lines joined
/// by single spaces.
fn bullets(text: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut fenced = false;
    let mut open = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            open = false;
            continue;
        }
        if fenced {
            continue;
        }
        if let Some(rest) = line.strip_prefix("- ") {
            out.push(rest.trim().to_string());
            open = true;
        } else if open && line.starts_with("  ") && !line.trim().is_empty() {
            let last = out.last_mut().expect("an open bullet");
            last.push(' ');
            last.push_str(line.trim());
        } else {
            open = false;
        }
    }
    out
}

/// The backticked spans of `text`, each with the text that follows it.
fn spans(text: &str) -> Vec<(&str, &str)> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(a) = rest.find('`') {
        let after = &rest[a + 1..];
        let Some(b) = after.find('`') else { break };
        out.push((&after[..b], &after[b + 1..]));
        rest = &after[b + 1..];
    }
    out
}

/// A JSON example of the docs, whose placeholders (`[u, v]`, `[p1, …, p7]`, `N`) are bare
/// identifiers: each becomes the number 0, so the example parses and keeps its shape.
fn example_value(text: &str) -> Value {
    let mut out = String::new();
    let mut chars = text.chars().peekable();
    let mut in_string = false;
    while let Some(c) = chars.next() {
        if in_string {
            out.push(c);
            if c == '\\' {
                out.extend(chars.next());
            } else if c == '"' {
                in_string = false;
            }
        } else if c == '"' {
            in_string = true;
            out.push(c);
        } else if c.is_ascii_alphabetic() || c == '_' {
            let mut word = c.to_string();
            while let Some(&n) = chars.peek().filter(|n| n.is_ascii_alphanumeric() || **n == '_') {
                word.push(n);
                chars.next();
            }
            match word.as_str() {
                "true" | "false" | "null" => out.push_str(&word),
                _ => out.push('0'),
            }
        } else {
            out.push(c);
        }
    }
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("example does not parse ({e}):\n{out}"))
}

fn is_field_name(s: &str) -> bool {
    !s.is_empty()
        && s.split('.').all(|part| {
            part.chars().next().is_some_and(|c| c.is_ascii_lowercase())
                && part
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        })
}

// ---------------------------------------------------------------------------------------
// The fields a section of docs/recording-format.md lists.

/// A JSON type as the doc gives it; `Any` where the doc gives none.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Number,
    String,
    Bool,
    /// With the length of the example's array of scalars, when it has one.
    Array(Option<usize>),
    Object,
    Any,
}

impl Kind {
    fn of(v: &Value) -> Kind {
        match v {
            Value::Null => Kind::Any,
            Value::Bool(_) => Kind::Bool,
            Value::Number(_) => Kind::Number,
            Value::String(_) => Kind::String,
            Value::Array(a) if !a.is_empty() && a.iter().all(|x| !x.is_array() && !x.is_object()) => {
                Kind::Array(Some(a.len()))
            }
            Value::Array(_) => Kind::Array(None),
            Value::Object(_) => Kind::Object,
        }
    }

    fn admits(self, v: &Value) -> bool {
        match (self, v) {
            (Kind::Any, _) => true,
            (Kind::Number, Value::Number(_)) | (Kind::String, Value::String(_)) | (Kind::Bool, Value::Bool(_)) => true,
            (Kind::Object, Value::Object(_)) => true,
            (Kind::Array(None), Value::Array(_)) => true,
            (Kind::Array(Some(n)), Value::Array(a)) => a.len() == n,
            _ => false,
        }
    }
}

/// Where a field is to be found.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scope {
    /// Every summary.
    Every,
    /// Summaries of closed-loop simulations ("A closed-loop simulation adds …").
    Simulation,
}

#[derive(Debug, Clone)]
struct Field {
    kind: Kind,
    nullable: bool,
    optional: bool,
    scope: Scope,
    /// For a string field: the values the doc allows (`mode`: `ibvs`, `pbvs` or `none`).
    values: Vec<String>,
    /// The exact value the doc gives (`format`).
    exact: Option<Value>,
}

impl Field {
    fn from_example(v: &Value) -> Self {
        Field {
            kind: Kind::of(v),
            nullable: v.is_null(),
            optional: false,
            scope: Scope::Every,
            values: Vec::new(),
            exact: None,
        }
    }
}

/// Paths are dotted, with `[]` after a key whose value is a list of objects
/// (`frames[].target_px.left`).
type Fields = BTreeMap<String, Field>;

fn example_fields(v: &Value, prefix: &str, out: &mut Fields) {
    let Value::Object(map) = v else { return };
    for (key, value) in map {
        let path = format!("{prefix}{key}");
        let mut field = Field::from_example(value);
        if key == "format" {
            field.exact = Some(value.clone());
        }
        out.insert(path.clone(), field);
        match value {
            Value::Object(_) => example_fields(value, &format!("{path}."), out),
            Value::Array(items) => {
                if let Some(first @ Value::Object(_)) = items.first() {
                    example_fields(first, &format!("{path}[]."), out);
                }
            }
            _ => {}
        }
    }
}

/// The path of a field named in a bullet: the example's field of that name (its last
/// components), else a new one: `frames[].name` when the bullet says "per frame", else
/// the name as given (top level, or dotted).
fn place(fields: &Fields, name: &str, note: &str) -> String {
    let matches: Vec<&String> = fields
        .keys()
        .filter(|p| *p == name || p.ends_with(&format!(".{name}")))
        .collect();
    match matches.as_slice() {
        [one] => (*one).clone(),
        [] if note.contains("per frame") => format!("frames[].{name}"),
        [] => name.to_string(),
        many => panic!("`{name}` names several fields of the example: {many:?}"),
    }
}

/// The text inside the parenthesis that opens `after` (" (optional, per frame, bool): …"),
/// or "".
fn parenthesis(after: &str) -> &str {
    let Some(rest) = after.strip_prefix(" (") else {
        return "";
    };
    let mut depth = 1;
    for (i, c) in rest.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => {
                depth -= 1;
                if depth == 0 {
                    return &rest[..i];
                }
            }
            _ => {}
        }
    }
    rest
}

/// The fields a section lists: the keys of its first JSON example (a placeholder name
/// stands for a number), then the bullets:
/// - a bullet that starts with a backticked name describes that field (placed by
///   [`place`]); "optional" in the parenthesis after it makes it optional, "bool" there
///   a boolean, "a list" an array; "null" anywhere in the bullet makes it nullable; a
///   bullet "`x`: `a`, `b` or `c` …" lists x's values;
/// - a bullet that starts "Optional" lists optional fields: each backticked name
///   followed by a parenthesis;
/// - a backticked JSON fragment (`"frame": N`) gives fields of the bullet's subject's
///   items (a list of objects), or top-level ones when the bullet has no subject; in a
///   bullet on what "a closed-loop simulation adds", of simulations only;
/// - `x: null`, or `x` followed by " null", makes x nullable.
fn section_fields(section_text: &str) -> Fields {
    let example = fenced_blocks(section_text, "json")
        .into_iter()
        .next()
        .expect("a JSON example");
    let mut fields = Fields::new();
    example_fields(&example_value(&example), "", &mut fields);
    for bullet in bullets(section_text) {
        let spans = spans(&bullet);
        let scope = if bullet.contains("closed-loop simulation") {
            Scope::Simulation
        } else {
            Scope::Every
        };
        let subject = bullet
            .starts_with('`')
            .then(|| spans[0])
            .filter(|(name, _)| is_field_name(name));
        let mut subject_path = None;
        let mut named: Vec<(&str, &str, bool)> = Vec::new(); // (name, after, optional bullet)
        if let Some((name, after)) = subject {
            named.push((name, after, false));
        } else if bullet.starts_with("Optional") {
            for (name, after) in &spans {
                if is_field_name(name) && after.starts_with(" (") {
                    named.push((name, after, true));
                }
            }
        }
        for (name, after, optional_bullet) in named {
            let note = parenthesis(after);
            let path = place(&fields, name, note);
            let field = fields.entry(path.clone()).or_insert(Field {
                kind: Kind::Any,
                nullable: false,
                optional: false,
                scope,
                values: Vec::new(),
                exact: None,
            });
            field.optional |= optional_bullet || note.starts_with("optional");
            if field.kind == Kind::Any {
                if note.split([',', ' ']).any(|w| w == "bool") {
                    field.kind = Kind::Bool;
                } else if after.contains("a list") || note.contains("3x3") {
                    field.kind = Kind::Array(None);
                }
            }
            if subject.is_some() {
                field.nullable |= bullet.split(|c: char| !c.is_ascii_alphabetic()).any(|w| w == "null");
                // "`mode`: `ibvs`, `pbvs` or `none` (…)": the values, when the text after
                // the colon up to the first parenthesis or full stop is only spans.
                if let Some(list) = after.strip_prefix(": ") {
                    let list = list
                        .split([' ', '.'])
                        .take_while(|w| !w.starts_with('('))
                        .collect::<Vec<_>>();
                    let words: Vec<&str> = list.iter().map(|w| w.trim_end_matches(',')).collect();
                    let all_spans = !words.is_empty()
                        && words
                            .iter()
                            .all(|w| *w == "or" || (w.len() > 2 && w.starts_with('`') && w.ends_with('`')));
                    if all_spans {
                        field.values = words
                            .iter()
                            .filter(|w| **w != "or")
                            .map(|w| w.trim_matches('`').to_string())
                            .collect();
                    }
                }
                subject_path = Some(path);
            }
        }
        for (span, after) in &spans {
            if span.starts_with('"') && span.contains("\":") {
                let prefix = match &subject_path {
                    Some(p) => format!("{p}[]."),
                    None => String::new(),
                };
                let optional = subject_path.as_ref().is_some_and(|p| fields[p].optional);
                let mut found = Fields::new();
                example_fields(&example_value(&format!("{{{span}}}")), &prefix, &mut found);
                for (path, mut field) in found {
                    field.optional |= optional;
                    field.scope = scope;
                    field.nullable = false; // the fragment's example values are not null
                    fields.entry(path).or_insert(field);
                }
            }
            let nullable_name = span
                .strip_suffix(": null")
                .or_else(|| after.starts_with(" null").then_some(*span))
                .filter(|n| is_field_name(n));
            if let Some(name) = nullable_name {
                let path = place(&fields, name, "");
                fields
                    .get_mut(&path)
                    .unwrap_or_else(|| panic!("`{name}` is said to be null but is not a field"))
                    .nullable = true;
            }
        }
    }
    fields
}

// ---------------------------------------------------------------------------------------
// Walking a written document along a path.

/// The objects that hold the last component of `path`, and that component.
fn parents<'a>(doc: &'a Value, path: &str) -> (Vec<&'a serde_json::Map<String, Value>>, String) {
    let parts: Vec<&str> = path.split('.').collect();
    let (last, init) = parts.split_last().expect("a path");
    let mut current: Vec<&Value> = vec![doc];
    for part in init {
        let (key, list) = match part.strip_suffix("[]") {
            Some(k) => (k, true),
            None => (*part, false),
        };
        let mut next = Vec::new();
        for v in current {
            match v.get(key) {
                Some(Value::Array(items)) if list => next.extend(items.iter()),
                Some(inner) if !list && inner.is_object() => next.push(inner),
                _ => {} // absent, null or of another type: checked at its own path
            }
        }
        current = next;
    }
    let objects = current.into_iter().filter_map(Value::as_object).collect();
    (objects, last.to_string())
}

/// A null the doc does not announce for the field itself, but that the doc's own words
/// elsewhere imply; each is allowed only under its condition (checked on the object that
/// holds the field).
struct ImpliedNull {
    path: &'static str,
    why: &'static str,
    when: fn(&serde_json::Map<String, Value>) -> bool,
}

const IMPLIED_NULLS: [ImpliedNull; 4] = [
    ImpliedNull {
        path: "frames[].command_robot_mm",
        why: "`mode`: … `none` (no command this frame)",
        when: |f| f.get("mode") == Some(&Value::from("none")),
    },
    ImpliedNull {
        path: "frames[].target_px",
        why: "`skipped`: a reason why a frame was not used (… marker not found …)",
        when: |f| f.get("skipped").is_some_and(Value::is_string),
    },
    ImpliedNull {
        path: "frames[].end_effector_px",
        why: "`skipped`: a reason why a frame was not used (… marker not found …)",
        when: |f| f.get("skipped").is_some_and(Value::is_string),
    },
    ImpliedNull {
        path: "calibration.at_frame",
        why: "`calibration.p`: `valid: false` with `p: null` when … could not calibrate",
        when: |c| c.get("valid") == Some(&Value::Bool(false)),
    },
];

/// Checks `doc` (one written document, named `what`) against `fields`; returns the
/// problems, and adds to `seen` the fields it writes.
fn check_document(
    what: &str,
    doc: &Value,
    fields: &Fields,
    is_simulation: bool,
    not_yet: &[(&str, &str)],
    seen: &mut BTreeSet<String>,
) -> Vec<String> {
    let mut problems = Vec::new();
    for (path, field) in fields {
        let (objects, key) = parents(doc, path);
        let present: Vec<&Value> = objects.iter().filter_map(|o| o.get(&key)).collect();
        if !present.is_empty() {
            seen.insert(path.clone());
        }
        if let Some((_, issue)) = not_yet.iter().find(|(p, _)| p == path) {
            if !present.is_empty() {
                problems.push(format!(
                    "{what}: `{path}` is written now: take it off NOT_YET_WRITTEN ({issue}) so that its type is checked"
                ));
            }
            continue;
        }
        if field.scope == Scope::Simulation && !is_simulation {
            if !present.is_empty() {
                problems.push(format!(
                    "{what}: `{path}` is for closed-loop simulations only, but written"
                ));
            }
            continue;
        }
        if !field.optional {
            if objects.is_empty() && !path.contains("[]") {
                problems.push(format!("{what}: nothing holds `{path}`"));
            }
            let missing = objects.iter().filter(|o| !o.contains_key(&key)).count();
            if missing > 0 {
                problems.push(format!(
                    "{what}: `{path}` missing in {missing} of {} objects",
                    objects.len()
                ));
            }
        }
        for (object, value) in objects.iter().filter_map(|o| o.get(&key).map(|v| (o, v))) {
            if value.is_null() {
                let implied = IMPLIED_NULLS.iter().find(|n| n.path == path);
                let allowed = field.nullable || implied.is_some_and(|n| (n.when)(object));
                if !allowed {
                    let hint = implied.map_or(String::new(), |n| format!(" (allowed only where {})", n.why));
                    problems.push(format!(
                        "{what}: `{path}` is null, the doc does not say it may be{hint}"
                    ));
                }
                continue;
            }
            if !field.kind.admits(value) {
                problems.push(format!(
                    "{what}: `{path}` = {value} is not of the doc's type {:?}",
                    field.kind
                ));
            }
            if !field.values.is_empty() && !field.values.iter().any(|v| value.as_str() == Some(v.as_str())) {
                problems.push(format!("{what}: `{path}` = {value} is none of {:?}", field.values));
            }
            if field.exact.as_ref().is_some_and(|e| e != value) {
                problems.push(format!("{what}: `{path}` = {value}, the doc says {:?}", field.exact));
            }
        }
    }
    problems
}

/// Every path `doc` writes (objects inside lists merged, as the doc describes them).
fn document_paths(v: &Value, prefix: &str, out: &mut BTreeSet<String>) {
    let Value::Object(map) = v else { return };
    for (key, value) in map {
        let path = format!("{prefix}{key}");
        out.insert(path.clone());
        match value {
            Value::Object(_) => document_paths(value, &format!("{path}."), out),
            Value::Array(items) => {
                for item in items.iter().filter(|i| i.is_object()) {
                    document_paths(item, &format!("{path}[]."), out);
                }
            }
            _ => {}
        }
    }
}

// ---------------------------------------------------------------------------------------
// The summary.

/// Optional fields the doc lists that the program does not write yet, with what they
/// will carry. A field written without being taken off this list fails the test, so
/// the list cannot outlive what it says.
const NOT_YET_WRITTEN: [(&str, &str); 0] = [];

/// Fields the program writes that the contract does not list, each with where it is
/// documented instead. A new field written without a line here (or in the contract) fails.
const WRITTEN_NOT_IN_CONTRACT: [(&str, &str); 2] = [
    (
        "calibration.k1",
        "README, \"Lens distortion\": the summary's calibration.k1 / k2",
    ),
    ("calibration.k2", "README, \"Lens distortion\""),
];

/// The fields of a rig change as the program writes them (a bundled run has none: the
/// object is made here from the library's own type, so that `rig_changes[]`'s fields are
/// checked too).
fn a_rig_change() -> Value {
    let change = stereoservo::summary::RigChange {
        frame: 160,
        statistic: 6.9e4,
        threshold: 47.9,
        residual_rms_px: 3.0,
        stations_dropped: 12,
        stale_calibration_frame: Some(40),
    };
    serde_json::json!({ "rig_changes": [change] })
}

#[test]
fn summaries_have_every_field_the_contract_lists_with_its_type() {
    let contract = doc("docs/recording-format.md");
    let fields = section_fields(section(&contract, "Summary output"));
    // The parse itself: the fields everyone relies on are there, with the doc's types.
    for (path, kind) in [
        ("frames_total", Kind::Number),
        ("calibration.p", Kind::Array(Some(7))),
        ("frames[].r_pq_rig_mm", Kind::Array(Some(3))),
        ("frames[].target_px.left", Kind::Array(Some(2))),
        ("simulation.final_true_error_mm", Kind::Number),
        ("frames[].moving", Kind::Bool),
    ] {
        assert_eq!(fields.get(path).map(|f| f.kind), Some(kind), "{path} in {fields:#?}");
    }
    assert!(fields["frames[].skipped"].nullable && fields["calibration.p"].nullable);
    assert!(fields["simulation.pbvs_from_step"].nullable && !fields["simulation.steps"].nullable);
    assert!(fields["rig_changes"].optional && fields["rig_changes[].frame"].optional);
    assert_eq!(fields["frames[].mode"].values, ["ibvs", "pbvs", "none"]);
    for (path, _) in NOT_YET_WRITTEN {
        assert!(
            fields.get(path).is_some_and(|f| f.optional),
            "NOT_YET_WRITTEN names `{path}`, which the contract does not list as optional"
        );
    }

    let dir = tempfile::tempdir().unwrap();
    let processed = dir.path().join("process.json");
    let simulated = dir.path().join("simulate.json");
    run_ok(bin().args(["process", "fixtures/paper", "--summary"]).arg(&processed));
    run_ok(bin().args(["simulate", "--summary"]).arg(&simulated));
    // A short rendered run of `scenario` (its summary).
    let rendered = |scenario: &str, steps: &str| {
        let path = dir.path().join(format!("{scenario}.json"));
        run_ok(
            bin()
                .args([
                    "simulate",
                    "--render",
                    "--scenario",
                    scenario,
                    "--max-steps",
                    steps,
                    "--summary",
                ])
                .arg(&path),
        );
        path
    };
    // Same-hue objects besides the mark: the first frames' end-effector is provisional.
    let same_hue = rendered("same-hue-room", "1");
    // Filmed while it moves: the frames in transit are `moving`, and the robot's lag
    // (found, 0 s) is reported as `calibration.robot_lag_s`.
    let transit = rendered("transit", "2");
    let documents = [
        ("process fixtures/paper --summary", read_json(&processed), false),
        ("simulate --summary", read_json(&simulated), true),
        ("a rig change (RigChange)", a_rig_change(), false),
        (
            "simulate --render --scenario same-hue-room --summary",
            read_json(&same_hue),
            true,
        ),
        (
            "simulate --render --scenario transit --summary",
            read_json(&transit),
            true,
        ),
    ];
    let mut problems = Vec::new();
    let mut seen = BTreeSet::new();
    for (what, value, is_simulation) in &documents {
        if what.starts_with("a rig change") {
            // Only the rig change's own fields: the rest of this object is not a summary.
            let only: Fields = fields
                .iter()
                .filter(|(p, _)| p.starts_with("rig_changes"))
                .map(|(p, f)| (p.clone(), f.clone()))
                .collect();
            problems.extend(check_document(what, value, &only, false, &NOT_YET_WRITTEN, &mut seen));
        } else {
            problems.extend(check_document(
                what,
                value,
                &fields,
                *is_simulation,
                &NOT_YET_WRITTEN,
                &mut seen,
            ));
        }
    }
    // The bundled run exercises what the checks need: frames with and without a command,
    // a valid calibration with r_pq, and the simulation object.
    let frames = documents[0].1["frames"].as_array().unwrap();
    assert!(
        frames.iter().any(|f| f["command_robot_mm"].is_array()) && frames.iter().any(|f| f["r_pq_rig_mm"].is_array())
    );
    // The doc lists no field that nothing writes (NOT_YET_WRITTEN aside).
    for path in fields.keys() {
        if !seen.contains(path) && !NOT_YET_WRITTEN.iter().any(|(p, _)| p == path) {
            problems.push(format!(
                "`{path}` is in the contract but no summary writes it: write it, or list it in NOT_YET_WRITTEN with what it will carry"
            ));
        }
    }
    // And the program writes nothing the contract does not list (or that is not accounted for).
    let mut paths = BTreeSet::new();
    for (_, value, _) in &documents[..2] {
        document_paths(value, "", &mut paths);
    }
    for path in &paths {
        // `rig_changes`: "a list of objects with at least `"frame": N`": more is allowed.
        let listed = fields.contains_key(path)
            || WRITTEN_NOT_IN_CONTRACT.iter().any(|(p, _)| p == path)
            || path.starts_with("rig_changes[].");
        if !listed {
            problems.push(format!(
                "the program writes `{path}`, which the contract does not list (document it, or list it in WRITTEN_NOT_IN_CONTRACT)"
            ));
        }
    }
    for (path, _) in WRITTEN_NOT_IN_CONTRACT {
        if !paths.contains(path) {
            problems.push(format!(
                "WRITTEN_NOT_IN_CONTRACT names `{path}`, which no summary writes"
            ));
        }
        if fields.contains_key(path) {
            problems.push(format!(
                "`{path}` is in the contract now: take it off WRITTEN_NOT_IN_CONTRACT"
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------
// A rendered recording: recording.json, frames.csv, truth.json.

/// Optional fields of recording.json that a rendered recording does not write.
const RECORDING_NOT_WRITTEN: [(&str, &str); 1] = [(
    "t0_unix_ns",
    "a rendered recording has no wall-clock start: written when the source has one (a bag converted to a folder)",
)];

#[test]
fn a_rendered_recording_has_every_field_the_contract_lists() {
    let contract = doc("docs/recording-format.md");
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    // Two commands: a short recording, but one with motion, so frames differ.
    run_ok(
        bin()
            .args(["simulate", "--render", "--max-steps", "2", "--record"])
            .arg(&rec),
    );

    let mut problems = Vec::new();
    let meta_fields = section_fields(section(&contract, "recording.json"));
    assert!(meta_fields.contains_key("markers.end_effector") && meta_fields["t0_unix_ns"].optional);
    let mut seen = BTreeSet::new();
    let meta = read_json(&rec.join("recording.json"));
    problems.extend(check_document(
        "recording.json",
        &meta,
        &meta_fields,
        false,
        &RECORDING_NOT_WRITTEN,
        &mut seen,
    ));
    assert_eq!(meta["rig_from_robot"].as_array().map(Vec::len), Some(3), "3x3: {meta}");

    let truth_fields = section_fields(section(&contract, "truth.json (synthetic recordings)"));
    assert_eq!(truth_fields["p"].kind, Kind::Array(Some(7)));
    let truth = read_json(&rec.join("truth.json"));
    problems.extend(check_document(
        "truth.json",
        &truth,
        &truth_fields,
        false,
        &[],
        &mut seen,
    ));
    for (what, fields, value) in [
        ("recording.json", &meta_fields, &meta),
        ("truth.json", &truth_fields, &truth),
    ] {
        let mut paths = BTreeSet::new();
        document_paths(value, "", &mut paths);
        for path in paths.iter().filter(|p| !fields.contains_key(*p)) {
            problems.push(format!("{what} has `{path}`, which the contract does not list"));
        }
    }

    // frames.csv: the doc's header, then rows as its bullets describe them.
    let frames_section = section(&contract, "frames.csv");
    let example = fenced_blocks(frames_section, "")
        .into_iter()
        .next()
        .expect("an example");
    let header = example.lines().next().unwrap();
    let csv = std::fs::read_to_string(rec.join("frames.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(header), "frames.csv's header against the contract's");
    let mut last: Option<(u64, f64)> = None;
    let mut rows = 0;
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), header.split(',').count(), "{line}");
        let frame: u64 = cells[0]
            .parse()
            .unwrap_or_else(|_| panic!("`frame` not an integer: {line}"));
        let t: f64 = cells[1]
            .parse()
            .unwrap_or_else(|_| panic!("`t_s` not a number: {line}"));
        if let Some((f0, t0)) = last {
            assert!(
                frame > f0 && t >= t0,
                "`frame` strictly increasing, in time order: {line}"
            );
        }
        last = Some((frame, t));
        for path in &cells[2..4] {
            assert!(
                rec.join(path).is_file(),
                "`left`/`right` relative to the recording: {path}"
            );
        }
        for cell in &cells[4..] {
            assert!(
                cell.is_empty() || cell.parse::<f64>().is_ok_and(f64::is_finite),
                "robot_*_mm: {line}"
            );
        }
        rows += 1;
    }
    assert_eq!(
        Some(rows),
        truth["frames"].as_array().map(Vec::len),
        "a truth frame per row"
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------
// The synopsis against `--help`.

/// How a value shown after a flag in a synopsis reads.
#[derive(Debug, PartialEq)]
enum Shown {
    /// A placeholder (`DIR`, `out.json`, `r11,...,r33`, `I/N`): says nothing of the default.
    Placeholder,
    /// A literal value (`25`, `0,0,0`, `yellow`): the default.
    Literal(String),
    /// Alternatives (`mixed|ibvs|pbvs-true`): the first is the default.
    Choice(Vec<String>),
}

fn is_literal_word(s: &str) -> bool {
    s.chars().next().is_some_and(|c| c.is_ascii_lowercase())
        && s.chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
}

fn is_literal_number(s: &str) -> bool {
    !s.is_empty() && s.split(',').all(|n| n.parse::<f64>().is_ok_and(f64::is_finite))
}

fn shown(value: &str) -> Shown {
    if is_literal_number(value) || is_literal_word(value) {
        Shown::Literal(value.to_string())
    } else if value.contains('|') && value.split('|').all(is_literal_word) {
        Shown::Choice(value.split('|').map(str::to_string).collect())
    } else {
        Shown::Placeholder
    }
}

/// `(command, flag, value)` for every `--flag VALUE` of a synopsis block (lines that start
/// with `stereoservo COMMAND`, and their indented continuations; `# …` comments dropped).
fn synopsis_flags(block: &str) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let mut command = String::new();
    for line in block.lines() {
        let line = line.split(" # ").next().unwrap_or("");
        if let Some(rest) = line.strip_prefix("stereoservo ") {
            command = rest.split_whitespace().next().unwrap_or("").to_string();
        } else if !line.starts_with(' ') {
            continue;
        }
        let tokens: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == '[' || c == ']')
            .filter(|t| !t.is_empty())
            .collect();
        for (i, token) in tokens.iter().enumerate() {
            let Some(flag) = token.strip_prefix("--") else { continue };
            let value = tokens.get(i + 1).filter(|v| !v.starts_with('-') && **v != "|");
            if let Some(value) = value {
                out.push((command.clone(), flag.to_string(), value.to_string()));
            }
        }
    }
    out
}

/// The help block of `--flag` in `help` (`stereoservo CMD --help`): from its line to the
/// next argument's; None when the command has no such flag.
fn flag_help<'a>(help: &'a str, flag: &str) -> Option<String> {
    let starts = |l: &str| {
        let t = l.trim_start();
        t.starts_with('-') && l.len() - t.len() <= 6
    };
    let lines: Vec<&'a str> = help.lines().collect();
    let named = |l: &str| {
        l.split(|c: char| c == ',' || c.is_whitespace())
            .any(|t| t == format!("--{flag}") || t.starts_with(&format!("--{flag}=")))
    };
    let at = lines.iter().position(|l| starts(l) && named(l))?;
    let end = lines[at + 1..]
        .iter()
        .position(|l| starts(l))
        .map_or(lines.len(), |k| at + 1 + k);
    Some(lines[at..end].join("\n"))
}

/// The default `[default: …]` of a help block (clap's, or the one a doc comment states),
/// brackets inside it kept.
fn stated_default(block: &str) -> Option<String> {
    let start = block.find("[default: ")? + "[default: ".len();
    let mut depth = 1;
    for (i, c) in block[start..].char_indices() {
        match c {
            '[' => depth += 1,
            ']' => {
                depth -= 1;
                if depth == 0 {
                    return Some(block[start..start + i].split_whitespace().collect::<Vec<_>>().join(" "));
                }
            }
            _ => {}
        }
    }
    None
}

/// Whether the value shown is the default stated: equal as text or as numbers (clap prints
/// 25.0 as `25`); a default stated as "[live] lost_after_s, 2" (from a config key) is its
/// last part.
fn same_default(shown: &str, stated: &str) -> bool {
    let numbers = |s: &str| -> Option<Vec<f64>> { s.split(',').map(|n| n.trim().parse::<f64>().ok()).collect() };
    let eq = |a: &str, b: &str| a == b || matches!((numbers(a), numbers(b)), (Some(x), Some(y)) if x == y);
    eq(shown, stated) || stated.rsplit_once(", ").is_some_and(|(_, last)| eq(shown, last))
}

fn synopsis_problems(doc_name: &str, block: &str) -> (Vec<String>, usize) {
    let mut help_of: BTreeMap<String, String> = BTreeMap::new();
    let mut problems = Vec::new();
    let mut checked = 0;
    for (command, flag, value) in synopsis_flags(block) {
        if matches!(command.as_str(), "run" | "plant") && !cfg!(feature = "live") {
            continue; // not in this build
        }
        let help = help_of.entry(command.clone()).or_insert_with(|| {
            let out = run_ok(bin().args([command.as_str(), "--help"]));
            String::from_utf8_lossy(&out.stdout).to_string()
        });
        let Some(block) = flag_help(help, &flag) else {
            problems.push(format!(
                "{doc_name}: `{command} --{flag}`: no such flag in `stereoservo {command} --help`"
            ));
            continue;
        };
        let stated = stated_default(&block);
        let default_shown = match shown(&value) {
            Shown::Placeholder => continue,
            Shown::Literal(v) => v,
            Shown::Choice(vs) => vs[0].clone(),
        };
        checked += 1;
        match stated {
            Some(d) if same_default(&default_shown, &d) => {}
            Some(d) => problems.push(format!(
                "{doc_name}: `{command} --{flag} {value}` shows {default_shown:?}, the default is [default: {d}]"
            )),
            None => problems.push(format!(
                "{doc_name}: `{command} --{flag} {value}` shows a value, but the flag has no default: show a placeholder"
            )),
        }
    }
    (problems, checked)
}

#[test]
fn the_synopses_show_the_defaults_that_help_states() {
    // The extraction itself.
    assert_eq!(shown("0,110,0"), Shown::Literal("0,110,0".into()));
    assert_eq!(shown("r11,...,r33"), Shown::Placeholder);
    assert_eq!(shown("out.json"), Shown::Placeholder);
    assert_eq!(shown("DIR|FILE.mcap"), Shown::Placeholder);
    assert_eq!(shown("pose|point"), Shown::Choice(vec!["pose".into(), "point".into()]));
    assert!(same_default("25", "25") && same_default("1.0", "1") && same_default("2", "[live] lost_after_s, 2"));
    assert!(!same_default("7", "0") && !same_default("0,110,0", "0,0,0"));
    assert_eq!(
        synopsis_flags("stereoservo simulate [--seed 7] [--render [--scenario a|b]]   # x --y 1\n  [--x-y Z]\n"),
        [
            ("simulate".to_string(), "seed".to_string(), "7".to_string()),
            ("simulate".into(), "scenario".into(), "a|b".into()),
            ("simulate".into(), "x-y".into(), "Z".into()),
        ]
    );

    let readme = doc("README.md");
    let live = doc("docs/live.md");
    let blocks = [
        (
            "README.md, Command line",
            fenced_blocks(section(&readme, "Command line"), "text"),
        ),
        ("docs/live.md, plant", fenced_blocks(section(&live, "`plant`"), "text")),
    ];
    let mut problems = Vec::new();
    let mut checked = 0;
    for (name, found) in &blocks {
        let block = found.first().unwrap_or_else(|| panic!("{name}: no synopsis block"));
        let (p, n) = synopsis_problems(name, block);
        problems.extend(p);
        checked += n;
    }
    // The synopses show a dozen defaults (seeds, controller, fps, …): a parse that found
    // none would check nothing.
    assert!(checked >= 10, "only {checked} values checked");
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------
// The README's configuration table against the configuration.

/// The keys the configuration accepts in `table` ("" for the top level, "render.photo"
/// for a nested one), from the refusal of an unknown key (`deny_unknown_fields` lists
/// what it expected).
fn config_keys(table: &str) -> BTreeSet<String> {
    let text = if table.is_empty() {
        "zz_probe = 0\n".to_string()
    } else {
        format!("[{table}]\nzz_probe = 0\n")
    };
    let err = stereoservo::config::AppConfig::from_toml(&text, Path::new("probe.toml"))
        .expect_err("an unknown key is refused")
        .to_string();
    let (_, expected) = err
        .split_once("unknown field `zz_probe`")
        .unwrap_or_else(|| panic!("[{table}] is not a table of the configuration: {err}"));
    let keys: BTreeSet<String> = spans(expected).into_iter().map(|(k, _)| k.to_string()).collect();
    assert!(!keys.is_empty(), "{err}");
    keys
}

/// What a row of the table says: its table, the keys it names (table, key), and the
/// `key = value` lines it gives (table, line).
struct ConfigRow {
    table: String,
    named: Vec<(String, String)>,
    assigned: Vec<(String, String)>,
    subtables: Vec<String>,
}

/// A row `| \`[t]\` | what | notable defaults |`: in each cell, `[t.sub]` (alone or before
/// `key = value`) switches the following spans to that table, `key = value` is a default,
/// `key` a key; other spans (`simulate --render`) are prose.
fn config_rows(readme: &str) -> Vec<ConfigRow> {
    let mut rows = Vec::new();
    for line in section(readme, "Configuration").lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let Some(table) = cells
            .get(1)
            .and_then(|c| c.strip_prefix("`["))
            .and_then(|c| c.strip_suffix("]`"))
        else {
            continue;
        };
        let mut row = ConfigRow {
            table: table.to_string(),
            named: Vec::new(),
            assigned: Vec::new(),
            subtables: Vec::new(),
        };
        for cell in &cells[2..] {
            let mut current = table.to_string();
            for (span, _) in spans(cell) {
                let mut rest = span;
                if let Some(inner) = rest.strip_prefix('[') {
                    let (sub, after) = inner.split_once(']').expect("a closed [table]");
                    current = sub.to_string();
                    row.subtables.push(sub.to_string());
                    rest = after.trim();
                }
                if let Some((key, _)) = rest.split_once(" = ") {
                    row.named.push((current.clone(), key.trim().to_string()));
                    row.assigned.push((current.clone(), rest.to_string()));
                } else if is_field_name(rest) && !rest.contains('.') {
                    row.named.push((current.clone(), rest.to_string()));
                }
            }
        }
        rows.push(row);
    }
    rows
}

#[test]
fn the_readme_configuration_table_names_real_keys_and_their_defaults() {
    use stereoservo::config::AppConfig;
    use stereoservo::sim::render::{PhotoBackground, RenderConfig};

    let rows = config_rows(&doc("README.md"));
    let mut problems = Vec::new();
    // Every table of the configuration has its row, and every row is a table.
    let tables: BTreeSet<String> = rows.iter().map(|r| r.table.clone()).collect();
    let top = config_keys("");
    if tables != top {
        problems.push(format!(
            "the table's rows {tables:?} are not the configuration's tables {top:?}"
        ));
    }
    let mut known: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut named = 0;
    for row in &rows {
        for sub in &row.subtables {
            let (parent, key) = sub.rsplit_once('.').expect("a nested table");
            if !known
                .entry(parent.to_string())
                .or_insert_with(|| config_keys(parent))
                .contains(key)
            {
                problems.push(format!("README names [{sub}], which the configuration does not have"));
            }
        }
        for (table, key) in &row.named {
            named += 1;
            if !known
                .entry(table.clone())
                .or_insert_with(|| config_keys(table))
                .contains(key)
            {
                problems.push(format!("README names `{key}` in [{table}], which has no such key"));
            }
        }
        // The defaults it gives are the defaults: the file of those lines alone loads as the
        // default configuration.
        let mut text = String::new();
        let mut last = String::new();
        for (table, line) in &row.assigned {
            if *table != last {
                text.push_str(&format!("[{table}]\n"));
                last = table.clone();
            }
            text.push_str(line);
            text.push('\n');
        }
        let loaded = match AppConfig::from_toml(&text, Path::new("readme-defaults.toml")) {
            Ok(c) => c,
            Err(e) => {
                problems.push(format!("README's [{}] defaults do not load: {e}", row.table));
                continue;
            }
        };
        let mut expected = AppConfig::default();
        if row.table == "render" && !row.assigned.is_empty() {
            let photo = row.assigned.iter().any(|(t, _)| t == "render.photo");
            expected.render = Some(RenderConfig {
                photo: photo.then(PhotoBackground::default),
                ..RenderConfig::default()
            });
        }
        let json = |c: &AppConfig| serde_json::to_value(c).expect("a configuration serialises");
        if json(&loaded) != json(&expected) {
            problems.push(format!(
                "README's [{}] defaults are not the defaults:\n{text}loaded {:#}\nexpected {:#}",
                row.table,
                json(&loaded)[row.table.as_str()],
                json(&expected)[row.table.as_str()]
            ));
        }
    }
    assert!(named >= 30, "only {named} keys found in the table");
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------
// The README's figures against the command that makes them.

/// The arguments of a documented command line (`cargo run --release -- CMD …` or
/// `stereoservo CMD …`), its comment dropped.
fn command_args(line: &str) -> Option<Vec<String>> {
    let line = line.split(" # ").next()?.trim();
    let rest = line
        .strip_prefix("cargo run --release -- ")
        .or_else(|| line.strip_prefix("stereoservo "))?;
    Some(rest.split_whitespace().map(str::to_string).collect())
}

fn flag_value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

#[test]
fn the_readme_figures_are_what_the_command_their_caption_names_makes() {
    let readme = doc("README.md");
    let text = section(&readme, "Reproducing the paper");
    let commands: Vec<Vec<String>> = fenced_blocks(text, "sh")
        .iter()
        .flat_map(|b| b.lines().filter_map(command_args).collect::<Vec<_>>())
        .collect();
    let writers: Vec<&Vec<String>> = commands
        .iter()
        .filter(|a| flag_value(a, "--plots") == Some("docs/figures"))
        .collect();
    let [evaluate] = writers.as_slice() else {
        panic!("one command writes docs/figures: {writers:?}")
    };
    assert_eq!(evaluate[0], "evaluate");
    let (summary, recording) = (&evaluate[1], &evaluate[2]);
    let makers: Vec<&Vec<String>> = commands
        .iter()
        .filter(|a| flag_value(a, "--summary") == Some(summary.as_str()))
        .collect();
    let [process] = makers.as_slice() else {
        panic!("one command writes {summary}: {makers:?}")
    };
    // The caption says what the figures are of: the recording and configuration of the
    // commands that make them.
    assert_eq!(process[0], "process", "{process:?}");
    assert_eq!(
        &process[1], recording,
        "the figures' summary is of the recording they are scored on"
    );
    let caption = text.split("```").last().unwrap();
    let config = flag_value(process, "--config").expect("a --config");
    for named in [format!("`{recording}`"), format!("`--config {config}`")] {
        assert!(caption.contains(&named), "the caption does not say {named}:\n{caption}");
    }

    // Run them, writing into a temporary folder instead of out/ and docs/figures.
    let dir = tempfile::tempdir().unwrap();
    let remap = |a: &String| -> PathBuf {
        match a.as_str() {
            "docs/figures" => dir.path().join("figures"),
            _ => match a.strip_prefix("out/") {
                Some(rest) => dir.path().join(rest),
                None => PathBuf::from(a),
            },
        }
    };
    for args in [process, evaluate] {
        run_ok(bin().args(args.iter().map(remap)));
    }
    let images: Vec<&str> = caption
        .split("](docs/figures/")
        .skip(1)
        .map(|rest| rest.split(')').next().unwrap())
        .collect();
    let mut made: Vec<String> = std::fs::read_dir(dir.path().join("figures"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    made.sort();
    let mut shown: Vec<String> = images.iter().map(|s| s.to_string()).collect();
    shown.sort();
    assert_eq!(made, shown, "the caption shows every figure the command makes");
    for name in &made {
        let tracked = std::fs::read(Path::new(ROOT).join("docs/figures").join(name)).unwrap();
        let fresh = std::fs::read(dir.path().join("figures").join(name)).unwrap();
        assert!(
            tracked == fresh,
            "docs/figures/{name} is not what `{}` then `{}` make: regenerate it with them",
            process.join(" "),
            evaluate.join(" ")
        );
    }
}

// ---------------------------------------------------------------------------------------
// docs/live.md's examples.

/// The keys of a JSON object, sorted.
fn keys(v: &Value) -> Vec<String> {
    v.as_object().expect("an object").keys().cloned().collect()
}

/// The number just before `marker` in `text` ("12 steps each" → 12).
fn number_before(text: &str, marker: &str) -> f64 {
    let at = text.find(marker).unwrap_or_else(|| panic!("no {marker:?}"));
    let word = text[..at].split_whitespace().last().unwrap();
    word.parse()
        .unwrap_or_else(|_| panic!("{word:?} before {marker:?} is not a number"))
}

#[test]
fn the_live_examples_are_what_a_run_writes_and_what_the_text_says() {
    let live = doc("docs/live.md");
    // The summary's `live` object: the fields `run` writes.
    let ends = section(&live, "How `run` ends");
    let block = fenced_blocks(ends, "json").into_iter().next().expect("the live object");
    let summary = example_value(&format!("{{{block}}}"));
    let example = &summary["live"];
    let written = serde_json::to_value(stereoservo::summary::LiveSummary {
        latency_ms: stereoservo::summary::LatencyMs {
            p50: Some(1.0),
            p99: Some(2.0),
        },
        pairs_dropped: 0,
        frames_dropped: 0,
        watchdog_holds: 0,
        holds: 0,
        commands: 0,
        stale_readings: 0,
        bad_messages: 0,
        clamped: 0,
        ended: "arrived".into(),
        wall_s: 0.0,
    })
    .unwrap();
    assert_eq!(
        keys(example),
        keys(&written),
        "docs/live.md's live object against LiveSummary"
    );
    assert_eq!(keys(&example["latency_ms"]), keys(&written["latency_ms"]));

    // The plant's report.
    let plant = section(&live, "`plant`");
    let report = example_value(&fenced_blocks(plant, "json").into_iter().next().expect("the report"));
    #[cfg(feature = "live")]
    {
        let written = serde_json::to_value(stereoservo::live::PlantReport {
            scenario: "paper".into(),
            seed: 0,
            steps: 0,
            approach_steps: vec![0],
            retreat_moves: 0,
            final_true_error_mm: 0.0,
            true_p: [0.0; 7],
            arrived: true,
            commands_received: 0,
            holds: 0,
            stale_commands_ignored: 0,
            frames_published: 0,
            frames_hidden: 0,
            ended: "arrived".into(),
            wall_s: 0.0,
        })
        .unwrap();
        assert_eq!(
            keys(&report),
            keys(&written),
            "docs/live.md's plant report against PlantReport"
        );
    }

    // One run: the two examples are of the same `paper` approach (seed 0, docs/live.md
    // says so), so the plant's steps are the commands `run` counted, it arrived, and both
    // agree with what the text says such a run measures.
    assert!(
        ends.contains("a `paper` approach, seed 0"),
        "the example says which run it is"
    );
    assert_eq!(
        (report["scenario"].as_str(), report["seed"].as_u64()),
        (Some("paper"), Some(0))
    );
    assert_eq!(report["steps"], example["commands"], "plant steps = run's commands");
    assert_eq!(
        (report["ended"].as_str(), example["ended"].as_str()),
        (Some("arrived"), Some("arrived"))
    );
    assert_eq!(report["arrived"], Value::Bool(true));
    let tests = section(&live, "Tests").split_whitespace().collect::<Vec<_>>().join(" ");
    let tests = tests.as_str();
    let steps = number_before(tests, "steps each");
    assert_eq!(
        report["steps"].as_f64(),
        Some(steps),
        "the example's steps against the text's {steps}"
    );
    // "`paper` 1.02–1.08 mm": the example's final error is one of those runs'.
    let measured = tests
        .split_once("steps each")
        .map(|(_, rest)| rest)
        .expect("the measured runs");
    let range = measured
        .split("`paper` ")
        .nth(1)
        .and_then(|r| r.split(" mm").next())
        .expect("paper's range");
    let (lo, hi) = range.split_once('–').expect("a range A–B");
    let (lo, hi): (f64, f64) = (lo.parse().unwrap(), hi.parse().unwrap());
    // Compared at the text's precision (its bounds' decimals): a live run's final error
    // moves in the third decimal from run to run, with the frames its timing lets through.
    let decimals = range.split(['–', '.']).nth(1).map_or(0, str::len) as i32;
    let scale = 10f64.powi(decimals);
    let err = report["final_true_error_mm"].as_f64().unwrap();
    let rounded = (err * scale).round() / scale;
    assert!(
        (lo..=hi).contains(&rounded),
        "final error {err} outside the text's {lo}–{hi} mm"
    );
    // The plant cannot have received more holds than `run` published.
    assert!(
        report["holds"].as_u64() <= example["holds"].as_u64(),
        "plant holds ≤ run's holds"
    );
}
