//! The peer table: `peers.md` (for people), `peers.csv` and `peers.json` (for tools).

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::PeersError;
use super::limits::Machine;

/// A goal of the issue, and whether this run met it.
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    pub text: String,
    pub met: bool,
}

/// One stage: ATI's figure, the peer's, the ratio, the floor, the goal and the output check.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub group: String,
    pub stage: String,
    /// `ns` (per call) or `ms` (latency), lower is better; `rps` or `images/s`, higher is better; `MB`.
    pub unit: String,
    pub ati: f64,
    pub ati_p10: f64,
    pub ati_p90: f64,
    pub peer_name: String,
    pub peer: Option<f64>,
    /// How many times better ATI is (peer / ATI for times, ATI / peer for rates); < 1: the peer wins.
    pub advantage: Option<f64>,
    /// The floor in `unit`, and what it is.
    pub bound: Option<f64>,
    pub bound_what: String,
    pub goal: Option<Goal>,
    /// Do the two compute the same thing on the shared inputs?
    pub outputs: String,
    pub note: String,
}

impl Row {
    pub fn new(group: &str, stage: &str, unit: &str) -> Row {
        Row {
            group: group.into(),
            stage: stage.into(),
            unit: unit.into(),
            ati: f64::NAN,
            ati_p10: f64::NAN,
            ati_p90: f64::NAN,
            peer_name: String::new(),
            peer: None,
            advantage: None,
            bound: None,
            bound_what: String::new(),
            goal: None,
            outputs: String::new(),
            note: String::new(),
        }
    }
    /// Rates (`rps`, `images/s`) are better higher; times and sizes lower.
    pub fn higher_is_better(&self) -> bool {
        self.unit == "rps" || self.unit.ends_with("/s")
    }
    /// Sets the peer's figure and the advantage.
    pub fn peer(mut self, name: &str, value: Option<f64>) -> Row {
        self.peer_name = name.into();
        self.peer = value;
        self.advantage = value
            .filter(|v| v.is_finite() && *v > 0.0 && self.ati > 0.0)
            .map(|p| if self.higher_is_better() { self.ati / p } else { p / self.ati });
        self
    }
    pub fn bound(mut self, value: f64, what: &str) -> Row {
        self.bound = value.is_finite().then_some(value);
        self.bound_what = what.into();
        self
    }
    pub fn goal(mut self, text: &str, met: bool) -> Row {
        self.goal = Some(Goal { text: text.into(), met });
        self
    }
    pub fn outputs(mut self, text: impl Into<String>) -> Row {
        self.outputs = text.into();
        self
    }
    pub fn note(mut self, text: impl Into<String>) -> Row {
        self.note = text.into();
        self
    }
    /// ATI's figure over the floor (1 = at the floor).
    pub fn over_bound(&self) -> Option<f64> {
        let b = self.bound?;
        (b > 0.0 && self.ati.is_finite()).then(|| if self.higher_is_better() { b / self.ati } else { self.ati / b })
    }
}

/// `ns` figures in the unit that reads best.
pub fn fmt_value(v: f64, unit: &str) -> String {
    if !v.is_finite() {
        return "—".into();
    }
    match unit {
        "ns" if v >= 1e6 => format!("{:.2} ms", v / 1e6),
        "ns" if v >= 1e3 => format!("{:.2} µs", v / 1e3),
        "ns" => format!("{v:.1} ns"),
        "ms" => format!("{v:.3} ms"),
        "rps" => format!("{v:.0} /s"),
        "images/s" => format!("{v:.2} images/s"),
        "MB" => format!("{v:.1} MB"),
        u => format!("{v:.3} {u}"),
    }
}

fn x(v: Option<f64>) -> String {
    v.filter(|v| v.is_finite()).map_or("—".into(), |v| if v >= 10.0 { format!("{v:.0}×") } else { format!("{v:.2}×") })
}

fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// Writes the Markdown, CSV and JSON reports; returns the Markdown.
pub fn write(out: &Path, rows: &[Row], machine: &Machine, header: &str) -> Result<String, PeersError> {
    let io = |p: &Path, e: std::io::Error| PeersError::Io(format!("writing {}: {e}", p.display()));
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let mut md = String::new();
    let _ = writeln!(md, "# ATI against its peers\n\n{header}\n");
    let _ = writeln!(
        md,
        "This machine, measured in the same run: sgemm {:.1} GFLOP/s (one thread), ln + exp {:.1} ns, loopback TCP \
            round trip {:.1} µs.\n",
        machine.sgemm_gflops,
        machine.ln_exp_ns,
        machine.loopback_rtt_ns / 1e3
    );
    let _ = writeln!(
        md,
        "| group | stage | ATI (p10–p90) | peer | peer's | ATI's advantage | floor | ATI / floor | goal | outputs |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let goal = r.goal.as_ref().map_or("".into(), |g| format!("{} {}", if g.met { "✅" } else { "❌" }, g.text));
        let spread = if r.ati_p10.is_finite() {
            format!(" ({}–{})", fmt_value(r.ati_p10, &r.unit), fmt_value(r.ati_p90, &r.unit))
        } else {
            String::new()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {}{} | {} | {} | {} | {} | {} | {} | {} |",
            cell(&r.group),
            cell(&r.stage),
            fmt_value(r.ati, &r.unit),
            spread,
            cell(&r.peer_name),
            r.peer.map_or("—".into(), |p| fmt_value(p, &r.unit)),
            x(r.advantage),
            r.bound.map_or("—".into(), |b| format!("{} ({})", fmt_value(b, &r.unit), cell(&r.bound_what))),
            x(r.over_bound()),
            cell(&goal),
            cell(&r.outputs)
        );
    }
    let notes: Vec<&Row> = rows.iter().filter(|r| !r.note.is_empty()).collect();
    if !notes.is_empty() {
        let _ = writeln!(md, "\n## Notes\n");
        for r in notes {
            let _ = writeln!(md, "- **{} / {}**: {}", r.group, r.stage, r.note);
        }
    }
    let p = out.join("peers.md");
    crate::provenance::write_md(&p, &md).map_err(|e| io(&p, e))?;

    let mut csv = String::from(
        "group,stage,unit,ati,ati_p10,ati_p90,peer_name,peer,advantage,bound,bound_what,ati_over_bound,goal,goal_met,\
            outputs\n",
    );
    let q = |s: &str| format!("\"{}\"", s.replace('"', "\"\""));
    let n = |v: Option<f64>| v.filter(|v| v.is_finite()).map_or(String::new(), |v| format!("{v}"));
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            q(&r.group),
            q(&r.stage),
            r.unit,
            n(Some(r.ati)),
            n(Some(r.ati_p10)),
            n(Some(r.ati_p90)),
            q(&r.peer_name),
            n(r.peer),
            n(r.advantage),
            n(r.bound),
            q(&r.bound_what),
            n(r.over_bound()),
            q(r.goal.as_ref().map_or("", |g| g.text.as_str())),
            r.goal.as_ref().map_or(String::new(), |g| g.met.to_string()),
            q(&r.outputs)
        );
    }
    let p = out.join("peers.csv");
    std::fs::write(&p, csv).map_err(|e| io(&p, e))?;
    let json = serde_json::json!({"machine": machine, "rows": rows});
    let p = out.join("peers.json");
    std::fs::write(&p, serde_json::to_string_pretty(&json).unwrap_or_default()).map_err(|e| io(&p, e))?;
    Ok(md)
}

/// The stages whose goal this run missed, one line each (`atid bench peers --check` fails on any).
pub fn unmet(rows: &[Row]) -> Vec<String> {
    rows.iter()
        .filter_map(|r| {
            let g = r.goal.as_ref().filter(|g| !g.met)?;
            let peer = match (r.peer, r.advantage) {
                (Some(p), Some(adv)) => format!("; {} {} ({adv:.2}×)", r.peer_name, fmt_value(p, &r.unit)),
                _ => String::new(),
            };
            Some(format!("{} / {}: goal {}, ATI {}{peer}", r.group, r.stage, g.text, fmt_value(r.ati, &r.unit)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_advantage_reads_the_same_way_for_times_and_rates() {
        let mut t = Row::new("g", "time", "ns");
        t.ati = 10.0;
        assert_eq!(t.peer("p", Some(40.0)).advantage, Some(4.0));
        let mut r = Row::new("g", "rate", "rps");
        r.ati = 3000.0;
        assert_eq!(r.peer("p", Some(1000.0)).advantage, Some(3.0));
        let mut i = Row::new("g", "images", "images/s");
        i.ati = 8.0;
        assert_eq!(i.peer("p", Some(4.0)).advantage, Some(2.0));
        let mut b = Row::new("g", "bounded", "ns");
        b.ati = 30.0;
        assert_eq!(b.bound(10.0, "floor").over_bound(), Some(3.0));
    }

    #[test]
    fn the_report_has_a_row_per_stage_and_quotes_its_cells() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = Row::new("camera", "QV | 224", "ns");
        a.ati = 1500.0;
        let rows = vec![a.peer("OpenCV", Some(6000.0)).goal("≥ 6×", false).outputs("same \"mean\"")];
        let m = Machine { sgemm_gflops: 10.0, ln_exp_ns: 20.0, loopback_rtt_ns: 30_000.0 };
        let md = write(dir.path(), &rows, &m, "test").unwrap();
        assert!(md.contains("| camera | QV \\| 224 | 1.50 µs | OpenCV | 6.00 µs | 4.00× |"), "{md}");
        assert!(md.contains("❌ ≥ 6×"));
        let csv = std::fs::read_to_string(dir.path().join("peers.csv")).unwrap();
        assert_eq!(csv.lines().count(), 2);
        assert!(csv.contains("\"same \"\"mean\"\"\""), "{csv}");
    }

    #[test]
    fn the_check_lists_exactly_the_missed_goals() {
        let mut a = Row::new("camera", "QV", "ns");
        a.ati = 1500.0;
        let mut b = Row::new("audio", "frame", "ns");
        b.ati = 100.0;
        let rows = vec![
            a.peer("OpenCV", Some(6000.0)).goal("≥ 6×", false),
            b.goal("≤ 2 µs", true),
            Row::new("imu", "x", "ns"),
        ];
        let u = unmet(&rows);
        assert_eq!(u, ["camera / QV: goal ≥ 6×, ATI 1.50 µs; OpenCV 6.00 µs (4.00×)"]);
        assert!(unmet(&rows[1..]).is_empty(), "a met goal and a row without one pass");
    }
}
