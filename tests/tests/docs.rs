//! The documentation holds together: every relative link in README.md, in `docs/` and in the
//! repository's other markdown files names a file or folder that exists, and every `#anchor`
//! names a heading of the markdown file it points into (GitHub's anchors: lower case, spaces
//! to '-', other punctuation dropped). README.md stays a front page of at most 300 lines; the
//! rest lives in `docs/`, by reader (docs/development.md, "Tests").

use std::collections::HashMap;
use std::fs;
use std::path::{Component, Path, PathBuf};

/// README.md's limit: a front page, not the manual.
const README_MAX_LINES: usize = 300;

/// The repository's root: this package is `tests/`.
fn repo_root() -> PathBuf {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    root.canonicalize()
        .unwrap_or_else(|e| panic!("repository root {}: {e}", root.display()))
}

/// Folders that hold no documentation of the repository's own: git's, the build output
/// (`target/`, `fuzz/target/`), npm's packages and the fuzzer's corpus.
fn skipped(rel: &Path) -> bool {
    let name = rel.file_name().and_then(|n| n.to_str()).unwrap_or("");
    matches!(name, ".git" | "target" | "node_modules") || rel == Path::new("fuzz/corpus")
}

/// Every `*.md` file under `dir` (relative to `root`), appended to `out` as a path relative
/// to `root`.
fn markdown_files(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
    let path = root.join(dir);
    let entries = fs::read_dir(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    for entry in entries {
        let entry = entry.unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
        let rel = dir.join(entry.file_name());
        let file_type = entry
            .file_type()
            .unwrap_or_else(|e| panic!("{}: {e}", rel.display()));
        if file_type.is_dir() {
            if !skipped(&rel) {
                markdown_files(root, &rel, out);
            }
        } else if rel.extension().is_some_and(|ext| ext == "md") {
            out.push(rel);
        }
    }
}

fn read(path: &Path) -> String {
    fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

/// Fenced code blocks, followed line by line: a fence is three or more '`' or '~', and the
/// block ends at a fence of the same character at least as long with nothing after it.
#[derive(Default)]
struct Fences {
    open: Option<(char, usize)>,
}

impl Fences {
    /// Whether `line` is code: a fence, or a line inside a fenced block.
    fn is_code(&mut self, line: &str) -> bool {
        let trimmed = line.trim_start();
        let fence = ['`', '~'].into_iter().find_map(|c| {
            let len = trimmed.chars().take_while(|&x| x == c).count();
            (len >= 3).then_some((c, len))
        });
        match (self.open, fence) {
            (None, Some(opened)) => {
                self.open = Some(opened);
                true
            }
            (Some((c, len)), Some((fence_c, fence_len)))
                if fence_c == c && fence_len >= len && trimmed[fence_len..].trim().is_empty() =>
            {
                self.open = None;
                true
            }
            (Some(_), _) => true,
            (None, None) => false,
        }
    }
}

/// `line` with each code span (`` `…` ``, any number of backticks) blanked out, so that a
/// link written as code is not taken for a link.
fn without_code_spans(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut rest = line;
    while let Some(start) = rest.find('`') {
        out.push_str(&rest[..start]);
        let ticks = rest[start..].chars().take_while(|&c| c == '`').count();
        let fence = &rest[start..start + ticks];
        let after = &rest[start + ticks..];
        match after.find(fence) {
            Some(end) => {
                out.push(' ');
                rest = &after[end + ticks..];
            }
            None => {
                out.push_str(fence);
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

/// The index in `s` of the ')' that closes a link target starting at `s[0]` (nested
/// parentheses balanced).
fn closing_paren(s: &str) -> Option<usize> {
    let mut depth = 0usize;
    for (i, c) in s.char_indices() {
        match c {
            '(' => depth += 1,
            ')' if depth == 0 => return Some(i),
            ')' => depth -= 1,
            _ => {}
        }
    }
    None
}

/// The targets of the inline links `[text](target)` and images `![text](target)` on one line
/// of prose: each `](` outside code starts one, since a link's text may begin on an earlier
/// line (a title after the target and `<…>` around it dropped).
fn link_targets(line: &str) -> Vec<String> {
    let line = without_code_spans(line);
    let mut targets = Vec::new();
    let mut rest = line.as_str();
    while let Some(at) = rest.find("](") {
        rest = &rest[at + 2..];
        let Some(end) = closing_paren(rest) else {
            break;
        };
        let target = rest[..end].split_whitespace().next().unwrap_or("");
        let target = target.trim_start_matches('<').trim_end_matches('>');
        targets.push(target.to_string());
        rest = &rest[end + 1..];
    }
    targets
}

/// The text of an ATX heading (`## Title`: up to three spaces of indent, one to six '#',
/// a closing run of '#' dropped), or None for any other line.
fn heading_text(line: &str) -> Option<&str> {
    let indent = line.len() - line.trim_start_matches(' ').len();
    if indent > 3 {
        return None;
    }
    let rest = &line[indent..];
    let level = rest.chars().take_while(|&c| c == '#').count();
    if !(1..=6).contains(&level) {
        return None;
    }
    let text = &rest[level..];
    if !(text.is_empty() || text.starts_with([' ', '\t'])) {
        return None;
    }
    let text = text.trim();
    let stripped = text.trim_end_matches('#');
    Some(if stripped.is_empty() || stripped.ends_with([' ', '\t']) {
        stripped.trim_end()
    } else {
        text
    })
}

/// GitHub's anchor for a heading: lower case, each space a '-', every character that is not
/// a letter, a digit, '-' or '_' dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            '-' | '_' => Some(c),
            c if c.is_alphanumeric() => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors of a markdown text's headings (outside code blocks), a repeated one numbered
/// as GitHub does: `name`, `name-1`, `name-2`, …
fn anchors(text: &str) -> Vec<String> {
    let mut fences = Fences::default();
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = Vec::new();
    for line in text.lines() {
        if fences.is_code(line) {
            continue;
        }
        let Some(heading) = heading_text(line) else {
            continue;
        };
        let base = slug(heading);
        let count = seen.entry(base.clone()).or_insert(0);
        out.push(if *count == 0 {
            base
        } else {
            format!("{base}-{count}")
        });
        *count += 1;
    }
    out
}

/// `path` with `.` and `..` resolved without the file system; None if it climbs out of the
/// folder it starts from or is absolute.
fn normalize(path: &Path) -> Option<PathBuf> {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    return None;
                }
            }
            Component::Normal(name) => out.push(name),
            Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    Some(out)
}

/// Checks every relative link of the markdown file `rel` (relative to `root`); each broken
/// one is pushed to `failures` as `file:line -> target: why`. Returns how many links were
/// checked.
fn check_file(
    root: &Path,
    rel: &Path,
    anchors_of: &mut HashMap<PathBuf, Vec<String>>,
    failures: &mut Vec<String>,
) -> usize {
    let text = read(&root.join(rel));
    let dir = rel.parent().unwrap_or(Path::new(""));
    let mut fences = Fences::default();
    let mut checked = 0;
    for (index, line) in text.lines().enumerate() {
        if fences.is_code(line) {
            continue;
        }
        let line_no = index + 1;
        for target in link_targets(line) {
            if ["http://", "https://", "mailto:"]
                .into_iter()
                .any(|scheme| target.starts_with(scheme))
            {
                continue;
            }
            checked += 1;
            let at = format!("{}:{line_no} -> {target}", rel.display());
            let (path_part, anchor) = match target.split_once('#') {
                Some((path_part, anchor)) => (path_part, Some(anchor)),
                None => (target.as_str(), None),
            };
            if path_part.is_empty() && anchor.is_none() {
                failures.push(format!("{at}: empty target"));
                continue;
            }
            let file = if path_part.is_empty() {
                rel.to_path_buf()
            } else {
                match normalize(&dir.join(path_part)) {
                    Some(file) => file,
                    None => {
                        failures.push(format!("{at}: leaves the repository"));
                        continue;
                    }
                }
            };
            let full = root.join(&file);
            if !full.exists() {
                failures.push(format!("{at}: no such file or folder {}", file.display()));
                continue;
            }
            if let Some(anchor) = anchor
                && file.extension().is_some_and(|ext| ext == "md")
            {
                let known = anchors_of
                    .entry(file.clone())
                    .or_insert_with(|| anchors(&read(&full)));
                if !known.iter().any(|a| a == anchor) {
                    failures.push(format!("{at}: no heading #{anchor} in {}", file.display()));
                }
            }
        }
    }
    checked
}

#[test]
fn every_relative_link_in_the_markdown_resolves() {
    let root = repo_root();
    let mut files = Vec::new();
    markdown_files(&root, Path::new(""), &mut files);
    files.sort();
    assert!(
        files.iter().any(|f| f.as_path() == Path::new("README.md")),
        "no README.md in {}",
        root.display()
    );
    assert!(
        files.iter().any(|f| f.starts_with("docs")),
        "no markdown under {}",
        root.join("docs").display()
    );
    let mut anchors_of = HashMap::new();
    let mut failures = Vec::new();
    let mut checked = 0;
    for rel in &files {
        checked += check_file(&root, rel, &mut anchors_of, &mut failures);
    }
    assert!(
        failures.is_empty(),
        "{} broken link(s) among the {checked} relative links of {} markdown files:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
}

#[test]
fn the_readme_is_a_front_page() {
    let path = repo_root().join("README.md");
    let lines = read(&path).lines().count();
    assert!(
        lines <= README_MAX_LINES,
        "{} has {lines} lines, at most {README_MAX_LINES}: move the details into docs/, by reader",
        path.display()
    );
}

#[test]
fn links_and_anchors_are_read_as_github_does() {
    assert_eq!(
        slug("rig-daq — the DAQ board on a serial port"),
        "rig-daq--the-daq-board-on-a-serial-port"
    );
    assert_eq!(
        slug("The thesis's results in closed loop"),
        "the-thesiss-results-in-closed-loop"
    );
    assert_eq!(
        slug("1.4 Reading the telemetry from Python"),
        "14-reading-the-telemetry-from-python"
    );
    assert_eq!(heading_text("## Title ##"), Some("Title"));
    assert_eq!(heading_text("# C#"), Some("C#"));
    assert_eq!(heading_text("#include <stdint.h>"), None);
    assert_eq!(
        anchors("# A\n```c\n# not a heading\n```\n## A\n"),
        ["a", "a-1"]
    );
    assert_eq!(
        link_targets("see [a](x.md#b), `[c](not-a-link)` and ![d](img.png \"title\")"),
        ["x.md#b", "img.png"]
    );
    assert_eq!(
        link_targets("[--arm] (not a link) and [e](<y.md>)"),
        ["y.md"]
    );
    assert_eq!(
        link_targets("text begun on the line before](z.md)"),
        ["z.md"]
    );
    assert_eq!(
        normalize(Path::new("docs/../core/README.md")),
        Some(PathBuf::from("core/README.md"))
    );
    assert_eq!(normalize(Path::new("docs/../../x")), None);
}
