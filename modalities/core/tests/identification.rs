//! The (ε, δ)-PAC consolidation rule on synthetic bandits with known means: over 1000 seeded runs
//! per problem it consolidates an arm that is truly ε-good in all but at most a δ share, it
//! consolidates tied arms instead of never, and LUCB and top-two Thompson reach the rule in fewer
//! pulls than ε-greedy; in learn mode an entry does not flip between tied arms.
//! `cargo test --release -p ati-core --test identification -- --nocapture` prints the figures.

#![allow(clippy::unwrap_used)] // test code: a failed unwrap is a failed run

use ati_core::Timestamp;
use ati_core::calibration::{Bandit, Bound, Consolidation, Strategy};
use ati_core::rng::Rng;

/// One problem: arm means, the zero arm, the reward noise.
struct Problem {
    name: &'static str,
    means: &'static [f64],
    zero: u16,
    noise: Noise,
    /// Pulls a run may take.
    budget: u32,
    /// The share of runs that must reach the rule within the budget.
    must_stop: f64,
}

#[derive(Clone, Copy)]
enum Noise {
    /// Gaussian with this sd, clamped into [0, 1].
    Gauss(f64),
    /// Bernoulli(mean): the heaviest noise a [0, 1] reward can have.
    Bernoulli,
}

const PROBLEMS: &[Problem] = &[
    // Every arm within ε of the best: any is ε-good; the zero arm should be taken.
    Problem {
        name: "ties within ε",
        means: &[0.50, 0.52, 0.50, 0.49, 0.51],
        zero: 2,
        noise: Noise::Gauss(0.15),
        budget: 5000,
        must_stop: 0.99,
    },
    // One clear winner.
    Problem {
        name: "clear winner",
        means: &[0.30, 0.40, 0.70, 0.45, 0.50],
        zero: 0,
        noise: Noise::Gauss(0.15),
        budget: 5000,
        must_stop: 0.99,
    },
    // The zero arm is 0.06 (just over ε) below the best: taking it is an error.
    Problem {
        name: "zero arm just not ε-good",
        means: &[0.50, 0.56, 0.45, 0.40, 0.30],
        zero: 0,
        noise: Noise::Gauss(0.15),
        budget: 5000,
        must_stop: 0.99,
    },
    // Bernoulli rewards, two arms within ε at the top.
    // Bernoulli rewards (sd ≈ 0.5, 3.3× the Gaussian problems', so ≈ 11× the pulls), two arms
    // within ε at the top.
    Problem {
        name: "Bernoulli, near tie",
        means: &[0.30, 0.55, 0.58, 0.40],
        zero: 1,
        noise: Noise::Bernoulli,
        budget: 20_000,
        must_stop: 0.8,
    },
    // Exact ties: only the tie rule tells the arms apart.
    Problem {
        name: "exact ties",
        means: &[0.5, 0.5, 0.5, 0.5, 0.5],
        zero: 2,
        noise: Noise::Gauss(0.15),
        budget: 5000,
        must_stop: 0.99,
    },
];

fn reward(rng: &mut Rng, mean: f64, noise: Noise) -> f64 {
    match noise {
        Noise::Gauss(sd) => (mean + sd * rng.normal()).clamp(0.0, 1.0),
        Noise::Bernoulli => f64::from(u8::from(rng.f64() < mean)),
    }
}

struct Outcome {
    /// Pulls until the rule first held, or `None` within the budget.
    pulls: Option<u32>,
    /// The arm it consolidated.
    arm: Option<u16>,
}

fn run_once(p: &Problem, strategy: Strategy, rule: Consolidation, seed: u64, budget: u32) -> Outcome {
    let mut b = Bandit::new(1, p.means.len() as u16, p.zero, strategy, seed);
    b.set_rule(rule);
    let mut env = Rng::seed(seed ^ 0x9e37_79b9_7f4a_7c15);
    for t in 1..=budget {
        let arm = b.select(0).arm;
        b.update(0, arm, reward(&mut env, p.means[usize::from(arm)], p.noise)).unwrap();
        if let Some(e) = b.consolidation_candidate(0) {
            return Outcome { pulls: Some(t), arm: Some(e.arm) };
        }
    }
    Outcome { pulls: None, arm: None }
}

struct Summary {
    stopped: usize,
    errors: usize,
    /// How often each arm was consolidated.
    taken: Vec<usize>,
    median_pulls: u32,
}

fn summarise(p: &Problem, strategy: Strategy, rule: Consolidation, runs: u64) -> Summary {
    let best = p.means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (mut stopped, mut errors, mut taken, mut pulls) = (0, 0, vec![0; p.means.len()], Vec::new());
    for seed in 0..runs {
        let o = run_once(p, strategy, rule, seed, p.budget);
        if let (Some(n), Some(a)) = (o.pulls, o.arm) {
            stopped += 1;
            pulls.push(n);
            errors += usize::from(p.means[usize::from(a)] < best - rule.epsilon);
            taken[usize::from(a)] += 1;
        }
    }
    pulls.sort_unstable();
    Summary { stopped, errors, taken, median_pulls: pulls.get(pulls.len() / 2).copied().unwrap_or(u32::MAX) }
}

const RUNS: u64 = 1000;

#[test]
fn lucb_with_the_default_rule_is_pac_on_every_problem() {
    let rule = Consolidation::default();
    for p in PROBLEMS {
        let s = summarise(p, Strategy::Lucb { uniform: 0.0 }, rule, RUNS);
        eprintln!(
            "{}: stopped {}/{RUNS}, errors {}, arms taken {:?}, median pulls {}",
            p.name, s.stopped, s.errors, s.taken, s.median_pulls
        );
        // Error: a consolidated arm more than ε below the best, counted over all runs.
        assert!(s.errors as f64 <= rule.delta * RUNS as f64, "{}: {} errors in {RUNS} runs", p.name, s.errors);
        // Ties are consolidated, not left open forever.
        assert!(s.stopped as f64 >= p.must_stop * RUNS as f64, "{}: stopped in only {}/{RUNS} runs", p.name, s.stopped);
    }
}

#[test]
fn tied_arms_prefer_the_zero_arm() {
    // All five arms are equal; L1's own setting is taken more often than any other arm.
    let p = PROBLEMS.iter().find(|p| p.name == "exact ties").unwrap();
    let s = summarise(p, Strategy::Lucb { uniform: 0.0 }, Consolidation::default(), RUNS);
    let z = s.taken[usize::from(p.zero)];
    assert!(s.taken.iter().enumerate().all(|(a, &n)| a == usize::from(p.zero) || n < z), "arms taken {:?}", s.taken);
}

/// Top-two Thompson with β = 1/2 (Russo 2016's choice) and the Thompson prior the configs use.
/// Its propensity estimate does not change what it plays, so one draw keeps these runs cheap.
const TOP_TWO: Strategy = Strategy::TopTwo { beta: 0.5, prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 1 };

#[test]
fn lucb_and_top_two_stop_sooner_than_epsilon_greedy() {
    let rule = Consolidation::default();
    for p in &PROBLEMS[..4] {
        let lucb = summarise(p, Strategy::Lucb { uniform: 0.0 }, rule, 200);
        let tt = summarise(p, TOP_TWO, rule, 200);
        let eg = summarise(p, Strategy::EPSILON_GREEDY, rule, 200);
        let ucb = summarise(p, Strategy::Ucb1 { c: 0.2 }, rule, 200);
        eprintln!(
            "{}: median pulls to the rule (runs stopped of 200): LUCB {} ({}), top-two {} ({}), ε-greedy {} ({}), \
                UCB1 c = 0.2 {} ({})",
            p.name,
            lucb.median_pulls,
            lucb.stopped,
            tt.median_pulls,
            tt.stopped,
            eg.median_pulls,
            eg.stopped,
            ucb.median_pulls,
            ucb.stopped
        );
        for (name, s) in [("LUCB", &lucb), ("top-two", &tt)] {
            assert!(s.stopped >= eg.stopped, "{}: {name} stopped {} vs ε-greedy {}", p.name, s.stopped, eg.stopped);
            assert!(
                s.median_pulls < eg.median_pulls,
                "{}: {name} median {} pulls vs ε-greedy {}",
                p.name,
                s.median_pulls,
                eg.median_pulls
            );
        }
    }
}

#[test]
fn top_two_with_the_default_rule_is_pac() {
    let rule = Consolidation::default();
    for p in PROBLEMS {
        let s = summarise(p, TOP_TWO, rule, RUNS);
        eprintln!(
            "top-two, {}: stopped {}/{RUNS}, errors {}, median pulls {}",
            p.name, s.stopped, s.errors, s.median_pulls
        );
        assert!(s.errors as f64 <= rule.delta * RUNS as f64, "{}: {} errors in {RUNS} runs", p.name, s.errors);
    }
}

#[test]
fn the_distribution_free_bound_never_errs_and_needs_more_pulls() {
    let eb = Consolidation { bound: Bound::EmpiricalBernstein { range: 1.0 }, ..Consolidation::default() };
    let p = &PROBLEMS[1];
    let s = summarise(p, Strategy::Lucb { uniform: 0.0 }, eb, 100);
    let post = summarise(p, Strategy::Lucb { uniform: 0.0 }, Consolidation::default(), 100);
    eprintln!("{}: EB median {} pulls, posterior {}", p.name, s.median_pulls, post.median_pulls);
    assert_eq!(s.errors, 0);
    assert_eq!(s.stopped, 100);
    assert!(s.median_pulls > post.median_pulls);
}

/// `n` rounds of one reward for every arm, each arm's drawn around its mean in `means`.
fn pull_all(b: &mut Bandit, rng: &mut Rng, means: &[f64], n: usize) {
    for _ in 0..n {
        for (arm, m) in means.iter().enumerate() {
            b.update(0, arm as u16, reward(rng, *m, Noise::Gauss(0.1))).unwrap();
        }
    }
}

#[test]
fn a_consolidated_entry_follows_new_evidence() {
    // Arm 1 looks best, then the world changes and arm 0 becomes clearly better.
    let mut b = Bandit::new(1, 2, 0, Strategy::default(), 1);
    let mut rng = Rng::seed(4);
    pull_all(&mut b, &mut rng, &[0.3, 0.6], 60);
    assert!(b.consolidate_context(0, Timestamp(1)));
    assert_eq!(b.table().get(0).map(|e| e.arm), Some(1));
    pull_all(&mut b, &mut rng, &[0.9, 0.4], 2000);
    b.consolidate_context(0, Timestamp(2));
    let e = b.table().get(0).unwrap();
    assert_eq!((e.arm, e.consolidated_at), (0, Timestamp(2)));
}

/// Learn mode as `serve` runs it: the rule re-runs after every pull. Returns how often the
/// table's entry changed arm after it first appeared, and the final entry's arm.
fn entry_changes(p: &Problem, strategy: Strategy, seed: u64, pulls: u32) -> (u32, Option<u16>) {
    let mut b = Bandit::new(1, p.means.len() as u16, p.zero, strategy, seed);
    let mut env = Rng::seed(seed ^ 0x9e37_79b9_7f4a_7c15);
    let (mut changes, mut last) = (0, None);
    for t in 1..=pulls {
        let arm = b.select(0).arm;
        b.update(0, arm, reward(&mut env, p.means[usize::from(arm)], p.noise)).unwrap();
        b.consolidate_context(0, Timestamp(u64::from(t)));
        let now = b.table().get(0).map(|e| e.arm);
        if last.is_some() && now != last {
            changes += 1;
        }
        last = now;
    }
    (changes, last)
}

#[test]
fn a_table_entry_does_not_flip_between_tied_arms() {
    // Two arms tied at the top, both ε-good; L1's own setting clearly worse.
    let p = Problem {
        name: "tied top pair",
        means: &[0.40, 0.60, 0.61, 0.45],
        zero: 0,
        noise: Noise::Gauss(0.15),
        budget: 3000,
        must_stop: 1.0,
    };
    let (mut changes, mut flipped, mut bad) = (0, 0, 0);
    for seed in 0..200 {
        let (c, last) = entry_changes(&p, Strategy::default(), seed, p.budget);
        changes += c;
        flipped += u32::from(c > 0);
        bad += u32::from(last.is_none_or(|a| a != 1 && a != 2));
    }
    eprintln!(
        "{}: {changes} entry changes in 200 runs of {} pulls, {flipped} runs changed at all, {bad} ended without an \
            ε-good entry",
        p.name, p.budget
    );
    assert_eq!(bad, 0);
    assert!(flipped <= 10, "{flipped} of 200 runs changed their entry");
}

#[test]
fn an_entry_gives_way_to_an_arm_that_is_clearly_better() {
    // The entry is arm 1; then arm 2 (not L1's) becomes clearly better and takes over.
    let mut b = Bandit::new(1, 3, 0, Strategy::default(), 1);
    let mut rng = Rng::seed(5);
    pull_all(&mut b, &mut rng, &[0.3, 0.6, 0.45], 60);
    assert!(b.consolidate_context(0, Timestamp(1)));
    assert_eq!(b.table().get(0).map(|e| e.arm), Some(1));
    // Arm 2 now has the higher mean, but the entry is still ε-good: it stays.
    pull_all(&mut b, &mut rng, &[0.3, 0.6, 0.64], 1000);
    let means: Vec<f64> = b.stats(0).iter().map(|s| s.mean()).collect();
    assert!(means[2] > means[1], "{means:?}");
    b.consolidate_context(0, Timestamp(2));
    assert_eq!(b.table().get(0).map(|e| (e.arm, e.consolidated_at)), Some((1, Timestamp(1))));
    pull_all(&mut b, &mut rng, &[0.3, 0.4, 0.9], 2000);
    b.consolidate_context(0, Timestamp(3));
    assert_eq!(b.table().get(0).map(|e| (e.arm, e.consolidated_at)), Some((2, Timestamp(3))));
}

#[test]
fn l1s_own_setting_takes_over_an_entry_once_it_is_e_good() {
    // The entry is arm 1 while L1's setting (arm 0) looks worse; then arm 0 turns out as good.
    let mut b = Bandit::new(1, 2, 0, Strategy::default(), 1);
    let mut rng = Rng::seed(6);
    pull_all(&mut b, &mut rng, &[0.3, 0.6], 60);
    assert!(b.consolidate_context(0, Timestamp(1)));
    assert_eq!(b.table().get(0).map(|e| e.arm), Some(1));
    pull_all(&mut b, &mut rng, &[0.62, 0.6], 3000);
    b.consolidate_context(0, Timestamp(2));
    assert_eq!(b.table().get(0).map(|e| (e.arm, e.consolidated_at)), Some((0, Timestamp(2))));
}
