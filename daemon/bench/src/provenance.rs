//! Who made a results file: every Markdown report a bench writes is headed by the command that
//! made it, the commit of the checkout it ran in, the date and the machine, so that a figure
//! quoted elsewhere can be traced to its run and remade.

use std::fmt::Write as _;
use std::path::Path;

/// The provenance lines, as a Markdown block quote.
pub fn header() -> String {
    let args: Vec<String> =
        std::env::args().enumerate().map(|(i, a)| if i == 0 { program(&a) } else { quote(&a) }).collect();
    let mut s = String::new();
    let _ = writeln!(s, "> Command: `{}`  ", args.join(" "));
    let _ = writeln!(s, "> Commit: {} · Date: {} · Machine: {}", commit(), utc_now(), machine());
    s
}

/// `text` with [`header`] after its first heading (or at the top when it has none).
pub fn headed(text: &str) -> String {
    match text.split_once('\n') {
        Some((first, rest)) if first.starts_with("# ") => {
            format!("{first}\n\n{}\n{}", header(), rest.trim_start_matches('\n'))
        }
        _ => format!("{}\n{text}", header()),
    }
}

/// Writes a Markdown report headed by its provenance.
pub fn write_md(path: &Path, text: &str) -> std::io::Result<()> {
    std::fs::write(path, headed(text))
}

/// The program's name; `ati-bench` is what `atid bench` runs, and is named so.
fn program(a: &str) -> String {
    match Path::new(a).file_name().map(|f| f.to_string_lossy()) {
        Some(f) if f == "ati-bench" => "atid bench".to_string(),
        Some(f) => f.into_owned(),
        None => a.to_string(),
    }
}

fn quote(a: &str) -> String {
    if !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_=.,:/+".contains(c)) {
        a.to_string()
    } else {
        format!("'{}'", a.replace('\'', "'\\''"))
    }
}

/// The working directory's commit (`+ changes` when tracked files differ from it), or why there is none.
fn commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "--short=12", "HEAD"]) {
        Some(c) if git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty()) => {
            format!("{c} + uncommitted changes")
        }
        Some(c) => c,
        None => "none (not run in a git checkout)".into(),
    }
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
    let cpu = read("/proc/cpuinfo")
        .lines()
        .find_map(|l| l.strip_prefix("model name")?.split_once(':').map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| std::env::consts::ARCH.into());
    let mem_gib = read("/proc/meminfo")
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:")?.trim().strip_suffix("kB")?.trim().parse::<f64>().ok())
        .map(|kb| kb / 1_048_576.0);
    let kernel = read("/proc/sys/kernel/osrelease").trim().to_string();
    let mut s = format!("{cores} cores, {cpu}");
    if let Some(m) = mem_gib {
        let _ = write!(s, ", {m:.0} GiB");
    }
    if !kernel.is_empty() {
        let _ = write!(s, ", Linux {kernel}");
    }
    let _ = write!(s, ", {} build", if cfg!(debug_assertions) { "debug" } else { "release" });
    s
}

/// Now, UTC, as `YYYY-MM-DD HH:MM UTC` (the civil date from days since 1970, Howard Hinnant's algorithm).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil(days);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02} UTC", rem / 3600, rem % 3600 / 60)
}

/// Days since 1970-01-01 → (year, month, day).
fn civil(days: i64) -> (i64, i64, i64) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_goes_after_the_title_and_names_its_run() {
        let h = headed("# Table 4\n\nrows\n");
        let lines: Vec<&str> = h.lines().collect();
        assert_eq!(lines[0], "# Table 4");
        assert!(
            lines[2].starts_with("> Command: `")
                && lines[3].starts_with("> Commit: ")
                && lines[3].contains(" · Date: 20"),
            "{h}"
        );
        assert!(lines[3].contains("cores") && h.ends_with("rows\n"), "{h}");
        assert!(headed("no title").starts_with("> Command: "));
        assert_eq!(quote("--out"), "--out");
        assert_eq!(quote("a b"), "'a b'");
    }

    #[test]
    fn the_civil_date_is_right_across_eras() {
        assert_eq!(civil(0), (1970, 1, 1));
        assert_eq!(civil(11_016), (2000, 2, 29));
        assert_eq!(civil(20_810), (2026, 12, 23));
        assert_eq!(civil(-1), (1969, 12, 31));
        assert!(utc_now().ends_with(" UTC") && utc_now().len() == "2026-12-23 13:00 UTC".len());
    }
}
