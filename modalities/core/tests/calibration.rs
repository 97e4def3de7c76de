//! L2: every strategy learns a synthetic 25-context × 9-arm problem with shrinking regret;
//! consolidation; infer mode; IPS/SNIPS recover a known policy's value from logged propensities.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use ati_core::Timestamp;
use ati_core::calibration::ope::{DecisionRecord, TablePolicy, evaluate};
use ati_core::calibration::table::LookupTable;
use ati_core::calibration::{Bandit, Mode, Strategy};
use ati_core::rng::Rng;

const CONTEXTS: u16 = 25;
const ARMS: u16 = 9;

/// Mean reward of each arm in each context: the best arm differs by context, gaps ≥ 0.1.
fn means() -> Vec<[f64; 9]> {
    let mut rng = Rng::seed(42);
    (0..CONTEXTS)
        .map(|_| {
            let best = rng.below(9) as usize;
            let mut m = [0.0; 9];
            for (a, v) in m.iter_mut().enumerate() {
                *v = if a == best { 0.8 } else { 0.2 + 0.5 * rng.f64() };
            }
            m
        })
        .collect()
}

fn pull(rng: &mut Rng, mean: f64) -> f64 {
    (mean + 0.15 * rng.normal()).clamp(0.0, 1.0)
}

fn run(strategy: Strategy) -> (Vec<f64>, Bandit) {
    let m = means();
    let mut env = Rng::seed(7);
    let mut b = Bandit::new(CONTEXTS, ARMS, 4, strategy, 11);
    let rounds = 25 * 400;
    let window = rounds / 5;
    let mut regret = vec![0.0; 5];
    for t in 0..rounds {
        let c = env.below(u32::from(CONTEXTS)) as u16;
        let ch = b.select(c);
        assert!(ch.propensity > 0.0 && ch.propensity <= 1.0);
        let mu = m[usize::from(c)];
        let best = mu.iter().copied().fold(0.0, f64::max);
        regret[t / window] += best - mu[usize::from(ch.arm)];
        b.update(c, ch.arm, pull(&mut env, mu[usize::from(ch.arm)])).unwrap();
    }
    (regret.into_iter().map(|r| r / window as f64).collect(), b)
}

fn check(name: &str, strategy: Strategy) {
    let (regret, b) = run(strategy);
    let m = means();
    let found = (0..CONTEXTS)
        .filter(|c| {
            let mu = m[usize::from(*c)];
            let best = (0..9).max_by(|x, y| mu[*x].total_cmp(&mu[*y])).unwrap();
            usize::from(b.greedy(*c)) == best
        })
        .count();
    eprintln!("{name}: per-round regret by fifth {regret:.3?}, best arm found in {found}/25 contexts");
    assert!(found >= 24, "{name} found the best arm in only {found}/25 contexts");
    assert!(regret[4] < regret[0] * 0.5, "{name}: regret did not shrink: {regret:?}");
    assert!(regret[4] <= regret[2] + 0.01, "{name}: regret grew late: {regret:?}");
}

#[test]
fn epsilon_greedy_finds_the_best_arms() {
    check("epsilon-greedy", Strategy::EPSILON_GREEDY);
}

#[test]
fn ucb1_finds_the_best_arms() {
    check("ucb1", Strategy::Ucb1 { c: 0.5 });
}

#[test]
fn thompson_finds_the_best_arms() {
    check("thompson", Strategy::Thompson { prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 16 });
}

#[test]
fn top_two_thompson_finds_the_best_arms() {
    check("top-two", Strategy::TopTwo { beta: 0.5, prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 16 });
}

#[test]
fn lucb_finds_the_best_arms() {
    check("lucb", Strategy::Lucb { uniform: 0.0 });
}

#[test]
fn consolidation_then_infer_mode_plays_only_the_table() {
    // LUCB samples what the rule needs: after 400 pulls a context every one consolidates.
    let (_, mut b) = run(Strategy::Lucb { uniform: 0.0 });
    let n = b.consolidate(Timestamp(99));
    assert_eq!(n, 25, "only {n} contexts consolidated");
    // ε-greedy leaves the poor arms with a few pulls each: the rule holds back rather than guess.
    let (_, mut eg) = run(Strategy::EPSILON_GREEDY);
    let n_eg = eg.consolidate(Timestamp(99));
    assert!(n_eg < n, "ε-greedy consolidated {n_eg}");
    let m = means();
    for c in 0..CONTEXTS {
        if let Some(e) = b.table().get(c) {
            let mu = m[usize::from(c)];
            assert_eq!(mu[usize::from(e.arm)], 0.8, "context {c} consolidated to a worse arm");
            assert_eq!(e.consolidated_at, Timestamp(99));
        }
    }
    b.set_mode(Mode::Infer);
    for c in 0..CONTEXTS {
        let ch = b.select(c);
        match b.table().get(c) {
            Some(e) => assert!(ch.arm == e.arm && ch.from_table && ch.propensity == 1.0),
            None => assert!(ch.arm == 4 && !ch.from_table),
        }
    }
    // A second consolidation with unchanged winners keeps the original timestamps.
    b.consolidate(Timestamp(500));
    assert!(b.table().entries.iter().flatten().all(|e| e.consolidated_at == Timestamp(99)));
}

#[test]
fn no_consolidation_without_evidence() {
    let mut b = Bandit::new(1, 3, 1, Strategy::default(), 1);
    for a in 0..3 {
        b.update(0, a, 0.5).unwrap();
    }
    assert_eq!(b.consolidate(Timestamp(1)), 0);
    assert!(b.update(0, 9, 0.1).is_err());
    assert!(b.update(0, 0, f64::NAN).is_err());
}

#[test]
fn tied_arms_consolidate_to_the_zero_arm_or_else_the_best_mean() {
    // Arms 0 and 1 tied at 0.6, arm 2 at 0.2. With the zero arm among the tied ones, it wins;
    // with the poor arm as the zero arm, the better of the tied pair does.
    for (zero, expect) in [(1u16, Some(1u16)), (0, Some(0)), (2, None)] {
        let mut b = Bandit::new(1, 3, zero, Strategy::default(), 1);
        let mut rng = Rng::seed(3);
        // Tied arms must each be pinned to well inside ε: about a thousand pulls at sd 0.15.
        for _ in 0..1000 {
            for a in 0..3 {
                let mu = if a == 2 { 0.2 } else { 0.6 };
                b.update(0, a, pull(&mut rng, mu)).unwrap();
            }
        }
        assert_eq!(b.consolidate(Timestamp(2)), 1, "zero arm {zero}");
        let got = b.table().get(0).map(|e| e.arm).unwrap();
        match expect {
            Some(a) => assert_eq!(got, a, "zero arm {zero}"),
            None => assert!(got < 2, "zero arm {zero}: consolidated the poor arm"),
        }
    }
}

#[test]
fn a_clear_runner_up_blocks_consolidation_until_it_is_ruled_out() {
    let mut b = Bandit::new(1, 2, 0, Strategy::default(), 1);
    let mut rng = Rng::seed(9);
    // Arm 1 beats the zero arm by 0.2 (4ε): with a handful of pulls the rule waits, with enough it
    // takes arm 1, never the zero arm.
    for n in 1..=100u32 {
        for a in 0..2 {
            b.update(0, a, pull(&mut rng, if a == 1 { 0.7 } else { 0.5 })).unwrap();
        }
        let c = b.consolidate(Timestamp(u64::from(n)));
        if n < 4 {
            assert_eq!(c, 0, "after {n} pulls each");
        }
        if c > 0 {
            assert_eq!(b.table().get(0).map(|e| e.arm), Some(1), "after {n} pulls each");
        }
    }
    assert_eq!(b.table().get(0).map(|e| e.arm), Some(1));
}

#[test]
fn tables_of_the_wrong_shape_are_refused() {
    let mut b = Bandit::new(CONTEXTS, ARMS, 4, Strategy::default(), 1);
    assert!(b.set_table(LookupTable::empty(24, ARMS)).is_err());
    let mut t = LookupTable::empty(CONTEXTS, ARMS);
    t.entries[3] =
        Some(ati_core::calibration::table::TableEntry { arm: 9, value: 0.5, visits: 1, consolidated_at: Timestamp(0) });
    assert!(b.set_table(t).unwrap_err().to_string().contains("context 3"));
}

#[test]
fn ips_recovers_the_value_of_a_known_table_from_adaptive_logs() {
    // Log with the learning ε-greedy bandit itself (adaptive, non-uniform propensities), then score
    // a fixed candidate table. Its true value is the mean over uniform contexts of its arms' means.
    let m = means();
    let mut env = Rng::seed(9);
    let mut b =
        Bandit::new(CONTEXTS, ARMS, 4, Strategy::EpsilonGreedy { epsilon: 0.6, decay: 0.0, min_epsilon: 0.6 }, 5);
    let mut logs = Vec::new();
    for t in 0..60_000u64 {
        let c = env.below(u32::from(CONTEXTS)) as u16;
        let ch = b.select(c);
        let r = pull(&mut env, m[usize::from(c)][usize::from(ch.arm)]);
        b.update(c, ch.arm, r).unwrap();
        logs.push(DecisionRecord {
            at: Timestamp(t),
            context: c,
            arm: ch.arm,
            propensity: ch.propensity,
            reward: Some(r),
        });
    }
    logs.push(DecisionRecord { at: Timestamp(0), context: 0, arm: 0, propensity: 0.0, reward: Some(1.0) });
    logs.push(DecisionRecord { at: Timestamp(0), context: 0, arm: 0, propensity: 0.5, reward: None });
    let mut table = LookupTable::empty(CONTEXTS, ARMS);
    let mut truth = 0.0;
    for c in 0..CONTEXTS {
        let arm = c % ARMS; // a mediocre, arbitrary table
        table.entries[usize::from(c)] = Some(ati_core::calibration::table::TableEntry {
            arm,
            value: 0.0,
            visits: 0,
            consolidated_at: Timestamp(0),
        });
        truth += m[usize::from(c)][usize::from(arm)] / f64::from(CONTEXTS);
    }
    let est = evaluate(&logs, &TablePolicy { table: &table, fallback: 4 });
    eprintln!(
        "truth {truth:.4}, IPS {:.4} ± {:.4}, SNIPS {:.4}, ESS {:.0}",
        est.ips, est.ips_stderr, est.snips, est.ess
    );
    assert_eq!(est.skipped, 2);
    assert!((est.ips - truth).abs() < 3.0 * est.ips_stderr.max(0.005), "IPS {} vs truth {truth}", est.ips);
    assert!((est.snips - truth).abs() < 0.02, "SNIPS {} vs truth {truth}", est.snips);
    // Wrong propensities (claiming the logger was deterministic) bias the estimate: the test has teeth.
    let lied: Vec<_> = logs.iter().map(|d| DecisionRecord { propensity: 1.0, ..*d }).collect();
    let bad = evaluate(&lied, &TablePolicy { table: &table, fallback: 4 });
    assert!((bad.ips - truth).abs() > 0.05, "uncorrected estimate {} is too close to {truth}", bad.ips);
}

/// An arm that is always diverted into another is not explored again, and does not keep its
/// context from consolidating; credited as the chosen arm, it would never separate from its twin.
#[test]
fn diverted_arms_are_skipped_and_do_not_block_consolidation() {
    // 3 arms, zero arm 1; arm 2 is always realised as arm 1; arm 0 is worse.
    let mu = [0.3, 0.7, 0.7];
    let mut rng = Rng::seed(5);
    let run = |realise: bool, rng: &mut Rng| {
        let mut b = Bandit::new(1, 3, 1, Strategy::Ucb1 { c: 0.5 }, 3);
        let mut chosen2 = 0;
        for _ in 0..300 {
            let ch = b.select(0);
            let realised = if ch.arm == 2 { 1 } else { ch.arm };
            chosen2 += u32::from(ch.arm == 2);
            let reward = pull(rng, mu[usize::from(realised)]);
            if realise {
                b.update_realised(0, ch.arm, realised, reward).unwrap();
            } else {
                b.update(0, ch.arm, reward).unwrap();
            }
        }
        (b, chosen2)
    };
    let (mut b, chosen2) = run(true, &mut rng);
    assert_eq!(chosen2, 1, "the diverted arm was explored again");
    assert!(!b.feasible(0, 2) && b.feasible(0, 0) && b.feasible(0, 1));
    assert_eq!(b.diverted(0), &[0, 0, 1]);
    assert_eq!(b.consolidate(Timestamp(1)), 1);
    assert_eq!(b.table().get(0).map(|e| e.arm), Some(1));
    // The same evidence credited to the chosen arms: arm 2 looks like a twin of arm 1 and keeps
    // being explored.
    let (_, naive_chosen2) = run(false, &mut rng);
    assert!(naive_chosen2 > 10, "arm 2 explored {naive_chosen2} times");
    // A NaN reward is refused and counts nothing.
    assert!(b.update_realised(0, 0, 1, f64::NAN).is_err());
    assert_eq!(b.diverted(0), &[0, 0, 1]);
}

/// LUCB keeps its next arm between decisions; every update of the context recomputes it.
#[test]
fn lucb_follows_every_update() {
    let mut b = Bandit::new(2, 3, 1, Strategy::Lucb { uniform: 0.0 }, 1);
    // Every arm short of the rule's pulls: the least pulled (the lowest index on ties) first.
    assert_eq!(b.select(0).arm, 0);
    assert_eq!(b.select(0).arm, 0, "no update, same arm");
    b.update(0, 0, 0.5).unwrap();
    assert_eq!(b.select(0).arm, 1);
    b.update(0, 1, 0.5).unwrap();
    assert_eq!(b.select(0).arm, 2);
    // The other context is untouched.
    assert_eq!(b.select(1).arm, 0);
    let ch = b.select(0);
    assert_eq!((ch.propensity, ch.from_table), (1.0, false));
    // With a uniform floor the propensity is that of the mixture.
    let mut u = Bandit::new(1, 4, 0, Strategy::Lucb { uniform: 0.2 }, 1);
    for _ in 0..50 {
        let ch = u.select(0);
        let p = if ch.arm == 0 { 0.8 + 0.05 } else { 0.05 };
        assert!((ch.propensity - p).abs() < 1e-12, "{ch:?}");
    }
}

/// A randomised strategy's logged propensity is the probability of what it chose: over many
/// choices from one state, each arm's share of choices matches its mean logged propensity.
#[test]
fn randomised_propensities_match_the_choice_frequencies() {
    for strategy in [
        Strategy::Thompson { prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 64 },
        Strategy::TopTwo { beta: 0.5, prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 64 },
        Strategy::Lucb { uniform: 0.3 },
    ] {
        let mut b = Bandit::new(1, 3, 0, strategy, 5);
        for (arm, rewards) in [(0u16, [0.50, 0.55, 0.45]), (1, [0.52, 0.60, 0.50]), (2, [0.30, 0.35, 0.40])] {
            for r in rewards {
                b.update(0, arm, r).unwrap();
            }
        }
        let n = 20_000;
        let (mut count, mut logged) = ([0u32; 3], [0f64; 3]);
        for _ in 0..n {
            let ch = b.select(0);
            count[usize::from(ch.arm)] += 1;
            logged[usize::from(ch.arm)] += ch.propensity;
        }
        for a in 0..3 {
            let share = f64::from(count[a]) / f64::from(n);
            let mean = if count[a] == 0 { 0.0 } else { logged[a] / f64::from(count[a]) };
            eprintln!("{strategy:?}: arm {a} chosen {share:.3}, logged propensity {mean:.3}");
            assert!(
                (share - mean).abs() < 0.05,
                "{strategy:?}: arm {a} chosen {share:.3} of the time, logged {mean:.3}"
            );
        }
    }
}
