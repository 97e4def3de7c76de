//! The contextual bandit: per-context arm statistics, five selectable strategies, learn/infer modes,
//! consolidation into a [`LookupTable`], and a propensity for every choice (for off-policy scoring).

use serde::{Deserialize, Serialize};

use super::identify::{Consolidation, Evidence, posterior_draw};
use super::table::{LookupTable, TableEntry};
use crate::clock::Timestamp;
use crate::rng::Rng;

/// How L2 explores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Strategy {
    /// Explore uniformly with probability ε(n) = max(min_epsilon, epsilon / (1 + n / decay)), n = the
    /// context's pulls (no decay when `decay` is 0); otherwise take the greedy arm.
    EpsilonGreedy { epsilon: f64, decay: f64, min_epsilon: f64 },
    /// UCB1: untried arms first, then mean + c·√(2 ln N / n).
    Ucb1 { c: f64 },
    /// Gaussian Thompson sampling: θ_a ~ N(mean_a, s²/(n_a + 1)) with a N(prior_mean, prior_sd²)
    /// prior for untried arms. Its propensity is estimated from `propensity_draws` replays.
    Thompson { prior_mean: f64, prior_sd: f64, propensity_draws: u16 },
    /// LUCB (Kalyanakrishnan et al. 2012), one pull at a time: the arms the consolidation rule
    /// decides between — the leader and its strongest challenger, the more uncertain of the two —
    /// until the rule holds, then the consolidated arm. With probability `uniform` a feasible
    /// arm drawn uniformly instead, so that every arm keeps a propensity above 0 (off-policy
    /// evaluation needs it); `uniform = 0` is deterministic (propensity 1).
    Lucb { uniform: f64 },
    /// Top-two Thompson sampling (Russo 2016), for identification: draw every arm's mean from the
    /// Student-t posterior the consolidation rule judges it by (an untried arm from
    /// N(prior_mean, prior_sd²)); with probability `beta` play the arm that won the draw,
    /// otherwise redraw until another arm wins (at most 64 redraws) and play that one. Its
    /// propensity is computed from each arm's share of `propensity_draws` winning draws.
    TopTwo { beta: f64, prior_mean: f64, prior_sd: f64, propensity_draws: u16 },
}

impl Strategy {
    /// ε-greedy with ε = 0.3 decaying over 100 pulls to 0.02.
    pub const EPSILON_GREEDY: Strategy = Strategy::EpsilonGreedy { epsilon: 0.3, decay: 100.0, min_epsilon: 0.02 };
}

impl Default for Strategy {
    /// LUCB with a 5 % uniform floor: it explores for the consolidation rule and keeps every
    /// arm's propensity ≥ 0.05/K.
    fn default() -> Self {
        Strategy::Lucb { uniform: 0.05 }
    }
}

/// Learn: explore and update. Infer: the consolidated table only (no exploration).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    #[default]
    Learn,
    Infer,
}

/// Running reward statistics of one arm in one context.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ArmStats {
    pub pulls: u32,
    pub sum: f64,
    pub sum_sq: f64,
}

impl ArmStats {
    #[inline]
    pub fn mean(&self) -> f64 {
        if self.pulls == 0 { 0.0 } else { self.sum / f64::from(self.pulls) }
    }
    pub fn sd(&self) -> f64 {
        if self.pulls < 2 {
            return f64::INFINITY;
        }
        let n = f64::from(self.pulls);
        ((self.sum_sq - self.sum * self.sum / n) / (n - 1.0)).max(0.0).sqrt()
    }
}

/// One choice of L2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    pub context: u16,
    pub arm: u16,
    /// Probability that the policy in force picks `arm` in `context` (1 for deterministic choices).
    pub propensity: f64,
    /// True when the arm came from the consolidated table.
    pub from_table: bool,
}

/// A reward that cannot be learned from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UpdateError {
    #[error("context {0} out of range")]
    Context(u16),
    #[error("arm {0} out of range")]
    Arm(u16),
    #[error("reward {0} is not finite")]
    Reward(f64),
}

#[derive(Debug, Clone)]
pub struct Bandit {
    contexts: u16,
    arms: u16,
    zero_arm: u16,
    strategy: Strategy,
    mode: Mode,
    rule: Consolidation,
    stats: Vec<ArmStats>,
    /// Per context and arm: how often the arm was chosen but L1 made it another arm's setting
    /// ([`Bandit::update_realised`]). An arm diverted more often than realised is infeasible
    /// there: it is not explored and does not block consolidation.
    diverted: Vec<u32>,
    /// Per context: how many arms are feasible (kept by `refresh`, read by every exploring select).
    feasible_n: Vec<u32>,
    /// Per context, kept current by `update`: total pulls and the greedy arm.
    totals: Vec<u32>,
    greedy: Vec<u16>,
    /// ε-greedy's current exploration rate per context (unused by other strategies).
    epsilon: Vec<f64>,
    /// LUCB's next arm per context, computed on the first select after the context's statistics
    /// (or the rule) changed: its tests are not repeated on every decision.
    lucb_next: Vec<Option<u16>>,
    table: LookupTable,
    rng: Rng,
}

/// ε-greedy's exploration rate after `n` pulls of a context.
fn epsilon_after(s: &Strategy, n: u32) -> f64 {
    match *s {
        Strategy::EpsilonGreedy { epsilon, decay, min_epsilon } => {
            let eps = if decay > 0.0 { epsilon / (1.0 + f64::from(n) / decay) } else { epsilon };
            eps.max(min_epsilon).clamp(0.0, 1.0)
        }
        _ => 0.0,
    }
}

impl Bandit {
    pub fn new(contexts: u16, arms: u16, zero_arm: u16, strategy: Strategy, seed: u64) -> Self {
        let contexts = contexts.max(1);
        let arms = arms.max(1);
        Self {
            contexts,
            arms,
            zero_arm: zero_arm.min(arms - 1),
            strategy,
            mode: Mode::Learn,
            rule: Consolidation::default(),
            stats: vec![ArmStats::default(); usize::from(contexts) * usize::from(arms)],
            diverted: vec![0; usize::from(contexts) * usize::from(arms)],
            feasible_n: vec![u32::from(arms); usize::from(contexts)],
            totals: vec![0; usize::from(contexts)],
            greedy: vec![zero_arm.min(arms - 1); usize::from(contexts)],
            epsilon: vec![epsilon_after(&strategy, 0); usize::from(contexts)],
            lucb_next: vec![None; usize::from(contexts)],
            table: LookupTable::empty(contexts, arms),
            rng: Rng::seed(seed),
        }
    }

    pub fn contexts(&self) -> u16 {
        self.contexts
    }
    pub fn arms(&self) -> u16 {
        self.arms
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn set_mode(&mut self, m: Mode) {
        self.mode = m;
    }
    pub fn strategy(&self) -> Strategy {
        self.strategy
    }
    /// The consolidation rule (which LUCB also explores for).
    pub fn rule(&self) -> &Consolidation {
        &self.rule
    }
    pub fn set_rule(&mut self, rule: Consolidation) {
        self.rule = rule;
        self.lucb_next.iter_mut().for_each(|n| *n = None);
    }
    pub fn table(&self) -> &LookupTable {
        &self.table
    }
    /// Replaces the table (after validating its shape).
    pub fn set_table(&mut self, t: LookupTable) -> Result<(), super::table::TableError> {
        t.validate(self.contexts, self.arms)?;
        self.table = t;
        Ok(())
    }
    pub fn reset(&mut self) {
        self.stats.iter_mut().for_each(|s| *s = ArmStats::default());
        self.diverted.iter_mut().for_each(|d| *d = 0);
        let arms = u32::from(self.arms);
        self.feasible_n.iter_mut().for_each(|n| *n = arms);
        self.totals.iter_mut().for_each(|t| *t = 0);
        let z = self.zero_arm;
        self.greedy.iter_mut().for_each(|g| *g = z);
        let e0 = epsilon_after(&self.strategy, 0);
        self.epsilon.iter_mut().for_each(|e| *e = e0);
        self.lucb_next.iter_mut().for_each(|n| *n = None);
        self.table = LookupTable::empty(self.contexts, self.arms);
    }
    /// The statistics of context `c`, one per arm.
    pub fn stats(&self, c: u16) -> &[ArmStats] {
        let a = usize::from(self.arms);
        let c = usize::from(c.min(self.contexts - 1));
        &self.stats[c * a..(c + 1) * a]
    }
    /// Per arm of context `c`: how often it was chosen but realised as another arm.
    pub fn diverted(&self, c: u16) -> &[u32] {
        let a = usize::from(self.arms);
        let c = usize::from(c.min(self.contexts - 1));
        &self.diverted[c * a..(c + 1) * a]
    }
    /// False once arm `arm` of context `c` has been diverted more often than realised.
    #[inline]
    pub fn feasible(&self, c: u16, arm: u16) -> bool {
        self.index(c, arm).is_ok_and(|i| self.diverted[i] <= self.stats[i].pulls)
    }
    /// Restores statistics (from the store).
    pub fn set_stats(&mut self, c: u16, arm: u16, s: ArmStats) -> Result<(), UpdateError> {
        let i = self.index(c, arm)?;
        self.stats[i] = s;
        self.refresh(c);
        Ok(())
    }

    /// Recomputes the cached total and greedy arm of context `c`.
    fn refresh(&mut self, c: u16) {
        let st = self.stats(c);
        let total = st.iter().map(|s| s.pulls).sum();
        let mut best = self.zero_arm;
        let mut best_v = f64::NEG_INFINITY;
        let mut feasible = 0;
        for (a, s) in st.iter().enumerate() {
            if !self.feasible(c, a as u16) {
                continue;
            }
            feasible += 1;
            if s.pulls > 0 && s.mean() > best_v {
                best_v = s.mean();
                best = a as u16;
            }
        }
        self.feasible_n[usize::from(c)] = feasible;
        self.totals[usize::from(c)] = total;
        self.greedy[usize::from(c)] = best;
        self.epsilon[usize::from(c)] = epsilon_after(&self.strategy, total);
        self.lucb_next[usize::from(c)] = None;
    }

    fn index(&self, c: u16, arm: u16) -> Result<usize, UpdateError> {
        if c >= self.contexts {
            return Err(UpdateError::Context(c));
        }
        if arm >= self.arms {
            return Err(UpdateError::Arm(arm));
        }
        Ok(usize::from(c) * usize::from(self.arms) + usize::from(arm))
    }

    /// The arm with the highest mean among tried feasible arms (lowest index on ties; the zero arm
    /// if none).
    #[inline]
    pub fn greedy(&self, c: u16) -> u16 {
        self.greedy[usize::from(c.min(self.contexts - 1))]
    }

    /// Chooses an arm for context `c` (clipped into range).
    #[inline]
    pub fn select(&mut self, c: u16) -> Choice {
        let c = c.min(self.contexts - 1);
        if self.mode == Mode::Infer {
            return match self.table.get(c) {
                Some(e) => Choice { context: c, arm: e.arm, propensity: 1.0, from_table: true },
                None => Choice { context: c, arm: self.zero_arm, propensity: 1.0, from_table: false },
            };
        }
        match self.strategy {
            Strategy::EpsilonGreedy { .. } => {
                let eps = self.epsilon[usize::from(c)];
                let greedy = self.greedy(c);
                // Exploration is uniform over the feasible arms (the zero arm always is): their
                // count is kept per context, and an exploring pick scans for the k-th one, so the
                // decision path allocates nothing.
                let nf = self.feasible_n[usize::from(c)].max(1);
                let arm = if self.rng.f64() < eps {
                    let k = self.rng.below(nf) as usize;
                    (0..self.arms).filter(|&a| self.feasible(c, a)).nth(k).unwrap_or(greedy)
                } else {
                    greedy
                };
                let uniform = eps / f64::from(nf);
                let propensity = if arm == greedy { 1.0 - eps + uniform } else { uniform };
                Choice { context: c, arm, propensity, from_table: false }
            }
            Strategy::Ucb1 { c: coef } => {
                let st = self.stats(c);
                let ok = |a: usize| self.feasible(c, a as u16);
                let arm = match st.iter().enumerate().position(|(a, s)| s.pulls == 0 && ok(a)) {
                    Some(a) => a as u16,
                    None => {
                        let total: f64 = st.iter().map(|s| f64::from(s.pulls)).sum();
                        let ln = total.ln();
                        let mut best = self.zero_arm;
                        let mut best_v = f64::NEG_INFINITY;
                        for (a, s) in st.iter().enumerate().filter(|&(a, s)| s.pulls > 0 && ok(a)) {
                            let v = s.mean() + coef * (2.0 * ln / f64::from(s.pulls)).sqrt();
                            if v > best_v {
                                best_v = v;
                                best = a as u16;
                            }
                        }
                        best
                    }
                };
                Choice { context: c, arm, propensity: 1.0, from_table: false }
            }
            Strategy::Thompson { prior_mean, prior_sd, propensity_draws } => {
                let arm = self.thompson_draw(c, prior_mean, prior_sd);
                let draws = propensity_draws.max(1);
                let mut hits = 1u32; // the draw that chose it counts
                for _ in 0..draws {
                    if self.thompson_draw(c, prior_mean, prior_sd) == arm {
                        hits += 1;
                    }
                }
                let propensity = f64::from(hits) / f64::from(u32::from(draws) + 1);
                Choice { context: c, arm, propensity, from_table: false }
            }
            Strategy::TopTwo { beta, prior_mean, prior_sd, propensity_draws } => {
                self.top_two(c, beta, prior_mean, prior_sd, propensity_draws)
            }
            Strategy::Lucb { uniform } => {
                let target = match self.lucb_next[usize::from(c)] {
                    Some(a) => a,
                    None => {
                        let a = self.evidence(c).lucb(&self.rule).map_or(self.zero_arm, |a| a as u16);
                        self.lucb_next[usize::from(c)] = Some(a);
                        a
                    }
                };
                let u = uniform.clamp(0.0, 1.0);
                if u == 0.0 {
                    return Choice { context: c, arm: target, propensity: 1.0, from_table: false };
                }
                let nf = self.feasible_n[usize::from(c)].max(1);
                let arm = if self.rng.f64() < u {
                    let k = self.rng.below(nf) as usize;
                    (0..self.arms).filter(|&a| self.feasible(c, a)).nth(k).unwrap_or(target)
                } else {
                    target
                };
                let share = u / f64::from(nf);
                let propensity = if arm == target { 1.0 - u + share } else { share };
                Choice { context: c, arm, propensity, from_table: false }
            }
        }
    }

    /// Top-two Thompson's choice in context `c` and its propensity.
    fn top_two(&mut self, c: u16, beta: f64, prior_mean: f64, prior_sd: f64, draws: u16) -> Choice {
        let beta = beta.clamp(0.0, 1.0);
        let leader = self.rule_draw(c, prior_mean, prior_sd);
        let arm = if self.rng.f64() < beta {
            leader
        } else {
            (0..64).map(|_| self.rule_draw(c, prior_mean, prior_sd)).find(|&a| a != leader).unwrap_or(leader)
        };
        // P(arm) = β·p(arm) + (1 − β)·Σ_{i ≠ arm} p(i)·p(arm)/(1 − p(i)), with p the arms' shares
        // of winning draws (the draw that chose counts, so p(arm) > 0).
        let mut wins = vec![0u32; usize::from(self.arms)];
        wins[usize::from(arm)] += 1;
        for _ in 0..draws.max(1) {
            wins[usize::from(self.rule_draw(c, prior_mean, prior_sd))] += 1;
        }
        let n = f64::from(u32::from(draws.max(1)) + 1);
        let p = |a: usize| f64::from(wins[a]) / n;
        let pa = p(usize::from(arm));
        let second: f64 =
            (0..wins.len()).filter(|&i| i != usize::from(arm) && p(i) < 1.0).map(|i| p(i) * pa / (1.0 - p(i))).sum();
        let propensity = (beta * pa + (1.0 - beta) * second).clamp(f64::MIN_POSITIVE, 1.0);
        Choice { context: c, arm, propensity, from_table: false }
    }

    fn evidence(&self, c: u16) -> Evidence<'_, impl Fn(usize) -> bool + '_> {
        Evidence {
            stats: self.stats(c),
            feasible: move |a: usize| self.feasible(c, a as u16),
            zero: usize::from(self.zero_arm),
            incumbent: self.table.get(c).map(|e| usize::from(e.arm)),
        }
    }

    /// The feasible arm whose drawn mean is highest: `draw` gives a tried arm's draw, an untried
    /// one is drawn from N(prior_mean, prior_sd²).
    fn draw_best(&mut self, c: u16, prior_mean: f64, prior_sd: f64, draw: impl Fn(&ArmStats, &mut Rng) -> f64) -> u16 {
        let base = usize::from(c) * usize::from(self.arms);
        let mut best = (self.zero_arm, f64::NEG_INFINITY);
        for i in 0..self.arms {
            if !self.feasible(c, i) {
                continue;
            }
            let s = self.stats[base + usize::from(i)];
            let v = if s.pulls == 0 { prior_mean + prior_sd * self.rng.normal() } else { draw(&s, &mut self.rng) };
            if v > best.1 {
                best = (i, v);
            }
        }
        best.0
    }

    /// Top-two's draw: tried arms from the Student-t posterior the consolidation rule uses.
    fn rule_draw(&mut self, c: u16, prior_mean: f64, prior_sd: f64) -> u16 {
        let rule_sd = self.rule.prior_sd;
        self.draw_best(c, prior_mean, prior_sd, |s, rng| posterior_draw(s, rule_sd, rng))
    }

    /// Thompson's draw: tried arms from N(mean, s²/(n + 1)).
    fn thompson_draw(&mut self, c: u16, prior_mean: f64, prior_sd: f64) -> u16 {
        self.draw_best(c, prior_mean, prior_sd, |s, rng| {
            let sd = if s.pulls < 2 { prior_sd } else { s.sd().max(0.01) };
            s.mean() + sd / f64::from(s.pulls + 1).sqrt() * rng.normal()
        })
    }

    /// Learns from one reward. In infer mode statistics still accumulate (they cost nothing and
    /// keep the table auditable) but the table only changes on [`Bandit::consolidate`].
    pub fn update(&mut self, c: u16, arm: u16, reward: f64) -> Result<(), UpdateError> {
        if !reward.is_finite() {
            return Err(UpdateError::Reward(reward));
        }
        let i = self.index(c, arm)?;
        let s = &mut self.stats[i];
        s.pulls += 1;
        s.sum += reward;
        s.sum_sq += reward * reward;
        self.refresh(c);
        Ok(())
    }

    /// Learns from one reward for the arm L1 actually `realised` after L2 chose `chosen` (see
    /// `Calibration::realised_arm`): the reward is `realised`'s, and `chosen` counts as diverted.
    pub fn update_realised(&mut self, c: u16, chosen: u16, realised: u16, reward: f64) -> Result<(), UpdateError> {
        if !reward.is_finite() {
            return Err(UpdateError::Reward(reward));
        }
        let i = self.index(c, chosen)?;
        self.index(c, realised)?;
        if chosen != realised {
            self.diverted[i] += 1;
        }
        self.update(c, realised, reward)
    }

    /// Applies the consolidation rule to every context; returns how many entries the table holds.
    pub fn consolidate(&mut self, now: Timestamp) -> usize {
        for c in 0..self.contexts {
            self.consolidate_context(c, now);
        }
        self.table.consolidated()
    }

    /// Applies the consolidation rule to context `c`; true when it holds an entry after. An entry
    /// whose arm is unchanged keeps its first consolidation time; one the evidence no longer
    /// supports stays until the rule picks another arm.
    pub fn consolidate_context(&mut self, c: u16, now: Timestamp) -> bool {
        let Some(e) = self.consolidation_candidate(c) else { return self.table.get(c).is_some() };
        let keep_time = self.table.get(c).filter(|old| old.arm == e.arm).map(|old| old.consolidated_at);
        if let Some(slot) = self.table.entries.get_mut(usize::from(c)) {
            *slot = Some(TableEntry { consolidated_at: keep_time.unwrap_or(now), ..e });
        }
        true
    }

    /// The entry context `c` would consolidate to now, if the rule holds (see [`Consolidation`]).
    pub fn consolidation_candidate(&self, c: u16) -> Option<TableEntry> {
        if c >= self.contexts {
            return None;
        }
        let arm = self.evidence(c).candidate(&self.rule)? as u16;
        let st = self.stats(c);
        Some(TableEntry {
            arm,
            value: st[usize::from(arm)].mean(),
            visits: st.iter().map(|s| s.pulls).sum(),
            consolidated_at: Timestamp::ZERO,
        })
    }
}
