//! The likelihood of a whole communication graph under the flooding model, and the search for
//! the graph it favours.
//!
//! ## The model
//! A manoeuvre floods the graph: the initiator turns, and every other drone turns when the
//! first message reaches it, one per-hop delay after one of its neighbours turned. Links are
//! two-way. With the per-hop delay law learned by [`crate::graph`] (density `f`, survival
//! `S(x) = P(delay > x)`), the turn of drone `v` at `t_v` in an episode has the density
//!
//! ```text
//! L_v = ε + Σ_{u ∈ N(v)} f(t_v − t_u) · Π_{w ∈ N(v), w ≠ u} S(t_v − t_w)
//! ```
//!
//! over its neighbours `N(v)` that turned in the episode: one of them delivered first, and the
//! others' messages had not arrived yet (survival evidence, as in NetRate). `ε` is the density
//! of a turn whose first message came from a drone whose turn was not seen. A turn made while
//! hidden enters as the interval it must lie in (the density is averaged over it, the
//! survival taken at its middle), so an occluded parent still explains its followers. That
//! interval is an estimate, narrowed from a first pass of the attribution, which can place it
//! a second or more from the turn; so its survival evidence is robust to that as a seen turn's
//! is to a wrong lag: with [`OUTLIER_SHARE`] the hidden turn lay elsewhere, where its message
//! had arrived or not at even odds (without it, one misplaced hidden parent cost the true graph
//! 16–33 nats in a manoeuvre, the floor of the survival). The
//! initiator's turn has no term. The log-likelihood of a graph is the sum of `ln L_v` over
//! every non-initial turn of every episode. `f` and `S` are robust: [`OUTLIER_SHARE`] of the
//! lags are taken to follow no law (a turn time measured wrong), spread evenly up to
//! [`TAIL_SPAN`] times the delay window's end, so that one odd manoeuvre cannot decide a
//! link.
//!
//! So a graph is penalised both for turns it cannot explain (no neighbour turned a delay
//! earlier) and for links that would have delivered much earlier than the drone turned (a
//! sibling that turned a whole hop before is no neighbour, and a tree's uncle is told apart
//! from a mesh's second parent: the uncle's link would often have been first).
//!
//! A drone that did not turn in an episode although a neighbour did was missed by the turn
//! detector (flooding reaches every neighbour): its turn enters as the interval the flood
//! allows ([`Cascades::impute_missed`]), so a missed parent does not hand its followers to an
//! uncle or a sibling that happens to fit. That interval starts a hop after the manoeuvre's
//! first seen turn, unless the manoeuvre began at a drone nobody saw turn (a missed neighbour
//! of the first seen turner), which moves it up to a hop before; the two are weighed by how
//! often each drone was seen to start a manoeuvre, so a missed drone of a swarm with one
//! leader is not spread over two hops of time that only a swarm taking turns at leading
//! allows (a seen sibling would fit its followers better). Its own time is no evidence: its
//! link's survival is averaged over every lag its interval allows, rather than taken at the
//! interval's middle (which can reach a hop before the manoeuvre's first seen turn and would
//! refuse a second parent for a time nobody saw).
//!
//! ## The search
//! Each link is a parameter with a prior: a swarm's graph is sparse and connected. Of the
//! `LINK_DEGREE · n / 2` links a mean degree of [`LINK_DEGREE`] gives, `n − 1` connect the
//! drones (the turns say which); the rest are spread over the other pairs, so a link beyond
//! those has the prior probability `p = max(1, LINK_DEGREE · n / 2 − (n − 1)) / (n(n − 1)/2 −
//! (n − 1))` (0.12 for 9 drones, 0.02 for 30): a tree's uncle that fits a few lags by chance
//! is not worth a link. Starting from the links that carried turns (those
//! [`crate::graph`] attributed), links are removed, added or put back one at a time, best
//! log-posterior gain first, while a change gains: a link that only ever explained a lag that
//! another neighbour explains as well, or whose messages would have arrived long before its
//! drone turned, goes. Once no single change gains, a link may move one of its ends (a drone's
//! parent swapped for another candidate), where that gains: a drone given to an uncle that
//! times as well as its true parent keeps it otherwise, since adding the parent first gives
//! the drone two parents, which the survival evidence refutes, and removing the uncle first
//! leaves it with none; the parent's nearness (below) then decides. A link may also move onto
//! a pair that is no candidate of its own, where the two drones turned in some manoeuvre with
//! one of them hidden and the attribution gave the pair a whole turn: weighing a hidden turn
//! as an interval, the attribution can hand a follower to its parent's sibling, and where the
//! hops are too short for second parents the search has no other way back. Such a move must
//! reach the odds of a proposed link (the search's `margin`, below), and never adds a link (the
//! link it replaced comes back only by moving back). Each kept link gets its posterior
//! probability given the others, `σ(ΔlnL + ln(p / (1 − p)))`, as its weight.
//!
//! The links it may add are second parents: pairs to which the attribution gave, summed over
//! the manoeuvres, the share of turns that keeps a carried link, without their being the
//! likeliest carrier often enough (a mesh drone that hears from two drones of the previous
//! hop is first reached by each in turn, and the attribution's per-drone parent weights hand
//! most wins to one). They are sought only where the shortest hop is three turn-time spreads
//! long (`analysis::weigh_links`). A tree's uncle is refused by its survival evidence: in the
//! manoeuvres where it turned well before the true parent, its message would have arrived
//! first. Where the uncle and the parent turn within a jitter of each other in every
//! manoeuvre, though, the uncle fits the timing about as well as a second parent does, and the
//! timing's verdict on it is a few nats either way. So, where the swarm's links follow
//! distance, each pair's prior log-odds is moved by what its drones' distance says
//! ([`crate::spatial`], learned from the pairs the timing labels under the carried links, and
//! zero where links do not follow distance): a second parent flies near the drone it reaches,
//! an uncle on another branch mostly does not. Where one drone starts every manoeuvre, every
//! pair of drones one hop apart from it (along the carried links) is put to the search as
//! well: such a link races the drone's other parent and is first now and then, so the timing
//! can show it even where the attribution handed every win to the other parent. Only the
//! likelihood proposes those pairs, on fractions of a nat per manoeuvre that rest on the shape
//! of the learned law, which gives a ring's or a tree's uncle as much where the law fits the
//! hops only roughly; so such a pair is linked only at posterior odds of 9:1 or more (the
//! search's `margin`; its weight is still its posterior). Once the verdict is a mesh, the
//! search runs a second time with more second parents: every pair whose link explains some
//! drone's turn better than its links do, best among the links it lacks, in the share and the
//! number of manoeuvres that keep a carried link ([`Cascades::best_fixes`]); the verdict stays
//! the first search's, because a tree's uncle that turns within half a hop of the true parent
//! in every manoeuvre is never refuted by survival, and more candidates let it in too. The
//! search does not try every pair: a sibling (two drones one hop from the same parent) turns
//! within a jitter of the other, which timing cannot tell from a link, and the sparse prior
//! keeps it out.
//!
//! ## Links that never carry a first arrival
//! With one leader, a ring's closing link joins the two drones that turn last, at the same
//! time: its messages always arrive after both turned, so it changes no likelihood and the
//! search leaves it out, and the graph reads as a line with its leader in the middle. A line
//! shows that pattern only when its fixed leader is exactly its middle drone (one of its `n`
//! drones), a ring from any leader: among labelled graphs there are `n!/2` lines and
//! `(n−1)!/2` rings, so a path centred on its leader is a ring with odds `n · exp(ΔlnL)`
//! against a line, where `ΔlnL` is the survival evidence of the closing link (two ends that
//! turn a hop apart contradict it). Where the swarm's links follow distance, the ends' distance
//! weighs in too: a ring's ends meet, a line's need not ([`crate::spatial`] learns from the
//! pairs the timing decides how far links follow distance, and gives the ends' likelihood
//! ratio `ΔlnD`; zero where they do not). So the odds are `n · exp(ΔlnL + ΔlnD)`.
//! [`ring_closure`] makes that decision and says why. The evidence is taken with the turns the
//! detector missed put in ([`Cascades::impute_missed`]), so that an end whose parent went
//! unseen is not explained by the other end instead, and a missed turn, whose own time is no
//! evidence, contradicts a link no further than the latest time its interval allows.

use std::collections::{BTreeSet, HashMap};

use crate::cancel::{Cancel, Cancelled};
use crate::episodes::Episode;
use crate::graph::DelayModel;

/// Mean degree behind the link prior: sparse and connected.
pub const LINK_DEGREE: f64 = 2.5;
/// Most link changes the search makes, per drone.
const CHANGES_PER_DRONE: usize = 4;
/// Share of hop timings that follow no law we know (a turn time measured wrong, a message
/// that was lost and sent again): they are spread evenly over [`TAIL_SPAN`] windows.
pub const OUTLIER_SHARE: f64 = 0.05;
/// The outliers' lags spread over `[0, TAIL_SPAN × the delay window's end]`.
const TAIL_SPAN: f64 = 3.0;
/// Floor of any survival, so that its logarithm stays finite.
const MIN_SURVIVAL: f64 = 1e-12;

/// One turn as the likelihood sees it.
#[derive(Debug, Clone, Copy)]
struct Turn {
    node: usize,
    lo: f64,
    hi: f64,
    /// `false` for a turn the detector missed, put in where the flood says it must lie.
    seen: bool,
    /// A missed turn lies in `[lo, hi]` if the manoeuvre began at its first seen turn, and in
    /// `[early, hi]` with probability `early_share` (the manoeuvre began at a drone nobody saw
    /// turn, up to a hop earlier). `early == lo` and no share for every other turn.
    early: f64,
    early_share: f64,
}

impl Turn {
    fn seen(node: usize, lo: f64, hi: f64) -> Turn {
        Turn {
            node,
            lo,
            hi,
            seen: true,
            early: lo,
            early_share: 0.0,
        }
    }

    /// A turn seen only as the interval it lay in (made while hidden).
    fn hidden(self) -> bool {
        self.seen && self.hi - self.lo > 1e-6
    }

    fn mid(self) -> f64 {
        0.5 * (self.lo + self.hi)
    }

    /// The expected time, over both of a missed turn's intervals.
    fn expected(self) -> f64 {
        self.mid() + 0.5 * self.early_share * (self.early - self.lo)
    }

    /// `f(start)` over the turn's intervals, each by its chance: `f(lo)`, mixed with
    /// `f(early)` where the turn may lie earlier.
    fn over_starts(self, f: impl Fn(f64) -> f64) -> f64 {
        let late = f(self.lo);
        if self.early_share <= 0.0 {
            return late;
        }
        (1.0 - self.early_share) * late + self.early_share * f(self.early)
    }
}

/// The episodes as node indices and turn intervals, with the delay law.
pub(crate) struct Cascades {
    n: usize,
    model: DelayModel,
    unseen: f64,
    /// Per episode: its turns in time order.
    episodes: Vec<Vec<Turn>>,
    /// Per episode, per node: index of its turn, or `usize::MAX`.
    at: Vec<Vec<usize>>,
    /// Whether a missed turn's survival evidence is taken at the latest time its interval
    /// allows instead of averaged over it ([`Cascades::missed_at_latest`]).
    missed_at_latest: bool,
}

fn key(a: usize, b: usize) -> (usize, usize) {
    (a.min(b), a.max(b))
}

impl Cascades {
    /// The episodes over `nodes` (labels not among them are left out).
    pub(crate) fn new(episodes: &[Episode], nodes: &[String], model: DelayModel) -> Self {
        let index: HashMap<&str, usize> = nodes
            .iter()
            .enumerate()
            .map(|(i, d)| (d.as_str(), i))
            .collect();
        let n = nodes.len();
        let mut eps = Vec::new();
        let mut at = Vec::new();
        for ep in episodes.iter().filter(|e| e.is_cascade()) {
            let turns: Vec<Turn> = ep
                .turns
                .iter()
                .filter_map(|t| {
                    Some(Turn::seen(
                        *index.get(t.drone.as_str())?,
                        t.t_min(),
                        t.t_max(),
                    ))
                })
                .collect();
            let mut pos = vec![usize::MAX; n];
            for (k, t) in turns.iter().enumerate() {
                pos[t.node] = k;
            }
            eps.push(turns);
            at.push(pos);
        }
        Cascades {
            n,
            model,
            unseen: model.unseen(),
            episodes: eps,
            at,
            missed_at_latest: false,
        }
    }

    /// Puts in the turns the detector missed. Under flooding a drone turns once a neighbour
    /// has, so a drone absent from an episode in which one of its neighbours in `links` turned
    /// did turn, unseen: no later than the longest delay after its earliest such neighbour,
    /// and no earlier than the shortest delay after the manoeuvre's first seen turn. Such a
    /// turn is an interval, as a hidden one is: it explains its followers instead of handing
    /// them to whichever other drone fits, and its own time is no evidence.
    ///
    /// When a neighbour of the first seen turner is missing too, the manoeuvre may instead
    /// have begun at that neighbour, unseen, and every missed turn may then lie as early as
    /// the longest delay before the first seen one. That happens with the odds of the missing
    /// neighbours starting a manoeuvre against the first seen turner's (each drone's share of
    /// the manoeuvres it was seen to start, one added to each count): a swarm whose one leader
    /// starts every manoeuvre gives a missed neighbour of the leader little room before it,
    /// where a swarm whose drones take turns leading gives it about even odds.
    pub(crate) fn impute_missed(&mut self, links: &[(usize, usize)]) {
        let mut adj: Vec<Vec<usize>> = vec![Vec::new(); self.n];
        for &(a, b) in links {
            if a < self.n && b < self.n && a != b {
                adj[a].push(b);
                adj[b].push(a);
            }
        }
        let mut starts = vec![1.0f64; self.n];
        for turns in &self.episodes {
            if let Some(first) = turns.first() {
                starts[first.node] += 1.0;
            }
        }
        for (turns, pos) in self.episodes.iter_mut().zip(&mut self.at) {
            let mut added = Vec::new();
            let Some(&first) = turns.first() else {
                // None of its turns is among these drones.
                continue;
            };
            let unseen_starts: f64 = adj[first.node]
                .iter()
                .filter(|&&w| pos[w] == usize::MAX)
                .map(|&w| starts[w])
                .sum();
            let early_share = unseen_starts / (unseen_starts + starts[first.node]);
            let (late_start, early_start) = (first.lo + self.model.lo, first.lo - self.model.hi);
            for u in 0..self.n {
                if pos[u] != usize::MAX {
                    continue;
                }
                let earliest = adj[u]
                    .iter()
                    .filter_map(|&w| turns.get(pos[w]))
                    .filter(|t| t.seen)
                    .min_by(|x, y| x.lo.total_cmp(&y.lo));
                if let Some(w) = earliest {
                    // No earlier than the manoeuvre's start allows, and at most one hop after
                    // its earliest neighbour.
                    let hi = w.hi + self.model.hi;
                    added.push(Turn {
                        node: u,
                        lo: late_start.min(hi),
                        hi,
                        seen: false,
                        early: early_start.min(hi),
                        early_share,
                    });
                }
            }
            if added.is_empty() {
                continue;
            }
            // The first seen turn stays first: it is the one whose time nobody explains.
            turns.extend(added);
            turns[1..].sort_by(|x, y| x.expected().total_cmp(&y.expected()));
            pos.iter_mut().for_each(|p| *p = usize::MAX);
            for (k, t) in turns.iter().enumerate() {
                pos[t.node] = k;
            }
        }
    }

    /// Takes a missed turn's survival evidence at the latest time its interval allows: a link
    /// from it is contradicted no further than that time would. For the closing link of a
    /// chain, which the path's shape proposes and only contradiction can refuse: the interval
    /// of a missed turn reaches back a hop before the manoeuvre's first seen turn, so the
    /// closure counts against the link only what the latest of those times allows. The link
    /// search averages over the interval, where an uncle must not gain from a parent's missed
    /// turn.
    pub(crate) fn missed_at_latest(mut self) -> Self {
        self.missed_at_latest = true;
        self
    }

    /// The outliers' lags spread over `[0, span]`, seconds.
    fn tail_span(&self) -> f64 {
        TAIL_SPAN * self.model.hi.max(1e-3)
    }

    /// A survival of the learned law mixed with the outliers' (both for the same lags).
    fn robust_survival(model: f64, tail: f64) -> f64 {
        ((1.0 - OUTLIER_SHARE) * model + OUTLIER_SHARE * tail).max(MIN_SURVIVAL)
    }

    /// The robust delay density: the learned law, with [`OUTLIER_SHARE`] of the lags anywhere
    /// in the tail span.
    fn density(&self, child: (f64, f64), parent: (f64, f64)) -> f64 {
        let span = self.tail_span();
        let lag = 0.5 * (child.0 + child.1) - 0.5 * (parent.0 + parent.1);
        let tail = if (0.0..=span).contains(&lag) {
            1.0 / span
        } else {
            0.0
        };
        (1.0 - OUTLIER_SHARE) * self.model.pair_density(child, parent) + OUTLIER_SHARE * tail
    }

    /// The robust survival, to match [`Cascades::density`].
    fn survival(&self, lag: f64) -> f64 {
        let tail = (1.0 - lag / self.tail_span()).clamp(0.0, 1.0);
        Self::robust_survival(self.model.survival(lag), tail)
    }

    /// The robust survival averaged over lags in `[a, b]`, for a turn whose time is only known
    /// to lie in an interval.
    fn mean_survival(&self, a: f64, b: f64) -> f64 {
        if b - a < 1e-6 {
            return self.survival(0.5 * (a + b));
        }
        let span = self.tail_span();
        // ∫ of the tail's survival, clamp(1 − x/span, 0, 1).
        let tail_integral = |x: f64| {
            if x <= 0.0 {
                x
            } else if x <= span {
                x - x * x / (2.0 * span)
            } else {
                0.5 * span
            }
        };
        let tail = (tail_integral(b) - tail_integral(a)) / (b - a);
        Self::robust_survival(self.model.mean_survival(a, b), tail)
    }

    /// The density of `me`'s turn given that `p`'s message reached it first: a missed turn's
    /// two intervals weighed by their chances.
    fn parent_density(&self, me: Turn, p: Turn) -> f64 {
        p.over_starts(|lo| self.density((me.lo, me.hi), (lo, p.hi)))
    }

    /// The chance that `p`'s message had not reached `me` by its turn. A missed turn's time is
    /// no evidence: averaged over every lag its intervals allow (or, with
    /// [`Cascades::missed_at_latest`], taken at the latest time they allow).
    fn parent_survival(&self, me: Turn, p: Turn) -> f64 {
        match (p.seen, self.missed_at_latest) {
            (true, _) if p.hidden() => {
                // A hidden turn's interval is an estimate (narrowed from a first pass): with the
                // outliers' share it lies elsewhere, where its message had arrived or not at even
                // odds.
                (1.0 - OUTLIER_SHARE) * self.survival(me.mid() - p.mid()) + OUTLIER_SHARE * 0.5
            }
            (true, _) => self.survival(me.mid() - p.mid()),
            (false, true) => self.survival(me.mid() - p.hi),
            (false, false) => p.over_starts(|lo| self.mean_survival(me.lo - p.hi, me.hi - lo)),
        }
    }

    /// Episodes with a cascade.
    pub(crate) fn len(&self) -> usize {
        self.episodes.len()
    }

    /// The prior log-odds of one link beyond the ones that connect the swarm: of the
    /// `LINK_DEGREE · n / 2` links the prior expects, `n − 1` connect the drones (and the turns
    /// say which); the rest, at least one, are spread over the other pairs.
    pub(crate) fn link_log_odds(&self) -> f64 {
        let n = self.n.max(3) as f64;
        let extra = (LINK_DEGREE * n / 2.0 - (n - 1.0)).max(1.0);
        let pairs = n * (n - 1.0) / 2.0 - (n - 1.0);
        let p = (extra / pairs).clamp(1e-6, 0.5);
        (p / (1.0 - p)).ln()
    }

    /// `ln L_v` of node `v`'s turn in episode `e` with neighbours `nb`, optionally with `extra`
    /// counted as a neighbour and `skip` not. Zero for a drone that did not turn or initiated.
    fn node_ll(
        &self,
        e: usize,
        v: usize,
        nb: &BTreeSet<usize>,
        extra: Option<usize>,
        skip: Option<usize>,
    ) -> f64 {
        let k = self.at[e][v];
        if k == usize::MAX || k == 0 {
            return 0.0;
        }
        let me = self.episodes[e][k];
        if !me.seen {
            return 0.0;
        }
        // (density of being first, ln survival) of every neighbour that turned early enough
        // to matter.
        let mut parts: Vec<(f64, f64)> = Vec::new();
        let mut consider = |u: usize| {
            if Some(u) == skip || u == v {
                return;
            }
            let j = self.at[e][u];
            if j == usize::MAX {
                return;
            }
            let p = self.episodes[e][j];
            if me.hi - p.early <= 0.0 {
                // Turned after v: its message came too late to matter.
                return;
            }
            let f = self.parent_density(me, p);
            parts.push((f, self.parent_survival(me, p).ln()));
        };
        for &u in nb {
            consider(u);
        }
        if let Some(x) = extra
            && !nb.contains(&x)
        {
            consider(x);
        }
        let total_ln_s: f64 = parts.iter().map(|p| p.1).sum();
        let first: f64 = parts
            .iter()
            .map(|&(f, ln_s)| f * (total_ln_s - ln_s).exp())
            .sum();
        (self.unseen * total_ln_s.exp() + first).max(1e-300).ln()
    }

    /// Per pair of drones not linked in `adj`: in how many manoeuvres its link is the one that
    /// would explain a drone's turn best of all the links it lacks, and better than the graph
    /// does (a turn whose lag from every neighbour is off the delay law, or less likely than
    /// from this drone). Only drones that turned within a delay window (and three blurs) of
    /// the turn are tried.
    pub(crate) fn best_fixes(&self, adj: &[BTreeSet<usize>]) -> HashMap<(usize, usize), usize> {
        let mut fixes: HashMap<(usize, usize), usize> = HashMap::new();
        let reach = self.model.hi + 3.0 * self.model.blur;
        for (e, turns) in self.episodes.iter().enumerate() {
            for (k, me) in turns.iter().enumerate().skip(1) {
                if !me.seen {
                    continue;
                }
                let v = me.node;
                let now = self.node_ll(e, v, &adj[v], None, None);
                let best = turns[..k]
                    .iter()
                    .filter(|p| p.node != v && !adj[v].contains(&p.node))
                    .filter(|p| me.mid() - p.mid() <= reach)
                    .map(|p| {
                        let gain = self.node_ll(e, v, &adj[v], Some(p.node), None) - now;
                        (p.node, gain)
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((u, gain)) = best
                    && gain > 0.0
                {
                    *fixes.entry(key(u, v)).or_default() += 1;
                }
            }
        }
        fixes
    }

    /// The log-posterior of the graph `links`, up to a constant: every turn's `ln L_v`, and
    /// the prior's log-odds for each link.
    pub(crate) fn log_posterior(&self, links: &[(usize, usize)]) -> f64 {
        let adj = adjacency(self.n, links);
        let count = adj.iter().map(BTreeSet::len).sum::<usize>() / 2;
        let mut total = count as f64 * self.link_log_odds();
        for e in 0..self.episodes.len() {
            for (v, nb) in adj.iter().enumerate() {
                total += self.node_ll(e, v, nb, None, None);
            }
        }
        total
    }

    /// The change of the log-likelihood if link `a`–`b` is toggled in `adj`.
    /// Every episode in which both turned counts: one where they turned far apart is survival
    /// evidence against the link.
    pub(crate) fn toggle_gain(&self, adj: &[BTreeSet<usize>], a: usize, b: usize) -> f64 {
        let present = adj[a].contains(&b);
        let mut gain = 0.0;
        for (e, pos) in self.at.iter().enumerate() {
            if pos[a] == usize::MAX || pos[b] == usize::MAX {
                continue;
            }
            for (v, u) in [(a, b), (b, a)] {
                let now = self.node_ll(e, v, &adj[v], None, None);
                let then = if present {
                    self.node_ll(e, v, &adj[v], None, Some(u))
                } else {
                    self.node_ll(e, v, &adj[v], Some(u), None)
                };
                gain += then - now;
            }
        }
        gain
    }

    /// Whether `a` and `b` both turned in some episode where one of them was seen only as an
    /// interval (turned while hidden).
    pub(crate) fn hidden_together(&self, a: usize, b: usize) -> bool {
        self.at.iter().enumerate().any(|(e, pos)| {
            pos[a] != usize::MAX
                && pos[b] != usize::MAX
                && [pos[a], pos[b]]
                    .iter()
                    .any(|&k| self.episodes[e][k].hidden())
        })
    }

    /// Over the episodes where both turned (seen): how many, the mean time from `a`'s turn to
    /// `b`'s, seconds (negative when `b` turned first), and the mean time between them
    /// whichever turned first.
    pub(crate) fn lead(&self, a: usize, b: usize) -> Lead {
        let mut sum = 0.0;
        let mut apart = 0.0;
        let mut count = 0;
        for (e, pos) in self.at.iter().enumerate() {
            let (i, j) = (pos[a], pos[b]);
            if i == usize::MAX || j == usize::MAX {
                continue;
            }
            let (x, y) = (self.episodes[e][i], self.episodes[e][j]);
            if !(x.seen && y.seen) {
                continue;
            }
            sum += y.mid() - x.mid();
            apart += (y.mid() - x.mid()).abs();
            count += 1;
        }
        let mean = |v: f64| if count > 0 { v / count as f64 } else { 0.0 };
        Lead {
            together: count,
            mean_s: mean(sum),
            apart_s: mean(apart),
        }
    }

    /// The link search: from `start`, the links that carried turns, toggles the link of best
    /// log-posterior gain among those and `extra` (candidates not in the graph at first) while
    /// one gains. Each pair's prior log-odds, [`Cascades::link_log_odds`], is moved by
    /// `shift(a, b)` (what the pair's distance says, where links follow distance; zero for a
    /// flat prior). A pair with a `margin(a, b)` above zero is linked only where its posterior
    /// log-odds reach that margin, not merely zero. Returns the links with each one's posterior
    /// probability given the others, or [`Cancelled`] once `cancel` is raised (looked at before
    /// every change). A link may also move one of its ends onto a pair of `movable`: a drone's
    /// parent swapped for another drone that may have been it, which is never added as a link
    /// of its own (that would give the drone a second parent, which a sibling's or an uncle's
    /// timing fits as well as a true one's).
    pub(crate) fn search(
        &self,
        start: &[(usize, usize)],
        extra: &[(usize, usize)],
        movable: &[(usize, usize)],
        shift: &dyn Fn(usize, usize) -> f64,
        margin: &dyn Fn(usize, usize) -> f64,
        cancel: Cancel<'_>,
    ) -> Result<Vec<WeighedLink>, Cancelled> {
        let n = self.n;
        let base_odds = self.link_log_odds();
        let odds_of = |a: usize, b: usize| base_odds + shift(a, b);
        let mut adj = adjacency(n, start);
        let valid = |&&(a, b): &&(usize, usize)| a != b && a < n && b < n;
        let mut candidates: Vec<(usize, usize)> = start
            .iter()
            .chain(extra)
            .filter(valid)
            .map(|&(a, b)| key(a, b))
            .collect();
        candidates.sort_unstable();
        candidates.dedup();
        // Pairs only a move may link, after the others.
        let mut move_only: Vec<(usize, usize)> = movable
            .iter()
            .filter(valid)
            .map(|&(a, b)| key(a, b))
            .filter(|c| candidates.binary_search(c).is_err())
            .collect();
        move_only.sort_unstable();
        move_only.dedup();
        // Which candidates a toggle may link: a pair of `movable` only by a move, and a link
        // moved onto one only by moving back, so that a move never adds a link.
        let mut may_add: Vec<bool> = vec![true; candidates.len()];
        may_add.extend(move_only.iter().map(|_| false));
        candidates.extend(move_only);
        let mut by_node: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, &(a, b)) in candidates.iter().enumerate() {
            by_node[a].push(i);
            by_node[b].push(i);
        }
        // Net gain of toggling each candidate: likelihood change plus the prior's.
        let net = |adj: &[BTreeSet<usize>], (a, b): (usize, usize)| {
            let g = self.toggle_gain(adj, a, b);
            let odds = odds_of(a, b) - margin(a, b);
            if adj[a].contains(&b) {
                g - odds
            } else {
                g + odds
            }
        };
        let mut gains: Vec<f64> = candidates.iter().map(|&c| net(&adj, c)).collect();
        let flip = |adj: &mut [BTreeSet<usize>], (a, b): (usize, usize)| {
            if !adj[a].remove(&b) {
                adj[a].insert(b);
                adj[b].insert(a);
            } else {
                adj[b].remove(&a);
            }
        };
        // The gains of moving a link's end, by (link, candidate): each depends on the links of
        // the three drones it touches, so it is computed again only once one of those changed.
        let mut moves: HashMap<(usize, usize), f64> = HashMap::new();
        let mut dirty = vec![true; n];
        for _ in 0..CHANGES_PER_DRONE * n + 16 {
            cancel.check()?;
            let mut changed: Vec<usize> = gains
                .iter()
                .enumerate()
                .filter(|&(i, _)| {
                    let (a, b) = candidates[i];
                    may_add[i] || adj[a].contains(&b)
                })
                .max_by(|x, y| x.1.total_cmp(y.1))
                .filter(|&(_, &g)| g > 1e-9)
                .map(|(i, _)| vec![i])
                .unwrap_or_default();
            if changed.is_empty() {
                // No single change gains: a link may move one of its ends, a drone's parent
                // swapped for one that explains its turns as well and flies nearer (adding the
                // other first would give the drone two parents, which the survival evidence
                // refutes).
                let mut best: Option<(f64, usize, usize)> = None;
                for (i, &(a, b)) in candidates.iter().enumerate() {
                    if !adj[a].contains(&b) {
                        continue;
                    }
                    let mut out = None;
                    for &j in by_node[a].iter().chain(&by_node[b]) {
                        let (c, d) = candidates[j];
                        if j == i || adj[c].contains(&d) {
                            continue;
                        }
                        let stale = [a, b, c, d].iter().any(|&v| dirty[v]);
                        let g = match moves.get(&(i, j)) {
                            Some(&g) if !stale => g,
                            _ => {
                                let out = *out.get_or_insert_with(|| net(&adj, (a, b)));
                                flip(&mut adj, (a, b));
                                let g = out + net(&adj, (c, d));
                                flip(&mut adj, (a, b));
                                moves.insert((i, j), g);
                                g
                            }
                        };
                        if g > best.map_or(1e-9, |b| b.0) {
                            best = Some((g, i, j));
                        }
                    }
                }
                dirty.iter_mut().for_each(|d| *d = false);
                match best {
                    Some((_, i, j)) => {
                        if !may_add[j] {
                            may_add[i] = false;
                        }
                        changed = vec![i, j];
                    }
                    None => break,
                }
            }
            let mut touched = Vec::new();
            for &i in &changed {
                let (a, b) = candidates[i];
                flip(&mut adj, (a, b));
                (dirty[a], dirty[b]) = (true, true);
                // Toggling a–b changes the terms of a and b: every candidate touching them.
                touched.extend(by_node[a].iter().chain(&by_node[b]).copied());
            }
            touched.sort_unstable();
            touched.dedup();
            for i in touched {
                gains[i] = net(&adj, candidates[i]);
            }
        }
        let mut out = Vec::new();
        for a in 0..n {
            for &b in &adj[a] {
                if a < b {
                    // Removing it would lose `−toggle_gain`; with the prior, its posterior.
                    let keep = -self.toggle_gain(&adj, a, b) + odds_of(a, b);
                    out.push(((a, b), sigmoid(keep)));
                }
            }
        }
        out.sort_by_key(|x| x.0);
        Ok(out)
    }
}

/// How two drones' turns relate over the episodes where both were seen to turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Lead {
    /// Episodes in which both turned.
    pub(crate) together: usize,
    /// Mean time from the first drone's turn to the second's, seconds.
    pub(crate) mean_s: f64,
    /// Mean time between their turns, whichever came first, seconds.
    pub(crate) apart_s: f64,
}

/// A link and its posterior probability given the others.
pub(crate) type WeighedLink = ((usize, usize), f64);

/// Each of `n` nodes' neighbours under the two-way `links` (self-links and nodes out of range
/// left out).
pub(crate) fn adjacency(n: usize, links: &[(usize, usize)]) -> Vec<BTreeSet<usize>> {
    let mut adj: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); n];
    for &(a, b) in links {
        if a != b && a < n && b < n {
            adj[a].insert(b);
            adj[b].insert(a);
        }
    }
    adj
}

pub(crate) fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// A ring's closing link, decided from a path's shape (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Closure {
    /// The path's two ends.
    pub(crate) ends: (usize, usize),
    /// Posterior probability of the ring against the line.
    pub(crate) ring: f64,
    /// The closing link's log-likelihood change (survival evidence; ≤ 0).
    pub(crate) survival_ll: f64,
    /// The log likelihood ratio of a link between the ends from where they fly.
    pub(crate) spatial_ll: f64,
}

/// The two ends of `links` where they form one path through all of `n` (at least four)
/// drones; `None` otherwise.
pub(crate) fn path_ends(n: usize, links: &[(usize, usize)]) -> Option<(usize, usize)> {
    if n < 4 || links.len() != n - 1 {
        return None;
    }
    let adj = adjacency(n, links);
    if adj.iter().any(|s| s.len() > 2 || s.is_empty()) {
        return None;
    }
    let ends: Vec<usize> = (0..n).filter(|&v| adj[v].len() == 1).collect();
    if ends.len() != 2 {
        return None;
    }
    // A connected path: walk it from one end.
    let mut order = vec![ends[0]];
    let mut prev = usize::MAX;
    while order.len() < n {
        let cur = *order.last()?;
        let next = adj[cur].iter().copied().find(|&x| x != prev)?;
        prev = cur;
        order.push(next);
    }
    (*order.last()? == ends[1]).then_some((ends[0], ends[1]))
}

/// When `links` form a path over `n` drones whose every episode started at its middle drone,
/// the odds of the ring that closes it against the line it is. `prior` is the log likelihood
/// ratio of a link between two drones from where they fly ([`crate::spatial`]; zero for none).
pub(crate) fn ring_closure(
    cascades: &Cascades,
    n: usize,
    links: &[(usize, usize)],
    prior: &dyn Fn(usize, usize) -> f64,
) -> Option<Closure> {
    let (a, b) = path_ends(n, links)?;
    let adj = adjacency(n, links);
    // The closing link's evidence: its messages must not have arrived before either end
    // turned. Ends that turn a hop or more apart (a line led from anywhere but its middle, or
    // from changing drones) contradict it; ends that turn together do not.
    let survival_ll = cascades.toggle_gain(&adj, a, b);
    let spatial_ll = prior(a, b);
    let log_odds = (n as f64).ln() + survival_ll + spatial_ll;
    Some(Closure {
        ends: (a, b),
        ring: sigmoid(log_odds),
        survival_ll,
        spatial_ll,
    })
}

/// What the final graph says of one link: the manoeuvres it carried first, who led, the lag.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Carried {
    /// Episodes in which the link was the likeliest first arrival.
    pub(crate) count: usize,
    /// … of which the lower-indexed drone led.
    pub(crate) led_by_first: usize,
    /// Summed lag over those episodes, seconds.
    pub(crate) lag_sum: f64,
}

impl Cascades {
    /// For every link of `links`: the episodes in which it was the likeliest first arrival of a
    /// turn, under the graph `links`.
    pub(crate) fn carried(&self, links: &[(usize, usize)]) -> HashMap<(usize, usize), Carried> {
        let mut adj: Vec<Vec<usize>> = vec![Vec::new(); self.n];
        for &(a, b) in links {
            adj[a].push(b);
            adj[b].push(a);
        }
        let mut out: HashMap<(usize, usize), Carried> = HashMap::new();
        for (e, turns) in self.episodes.iter().enumerate() {
            for me in turns.iter().skip(1).filter(|t| t.seen) {
                let v = me.node;
                let best = adj[v]
                    .iter()
                    .filter_map(|&u| {
                        let j = self.at[e][u];
                        let p = *self.episodes[e].get(j)?;
                        let f = self.parent_density(*me, p);
                        (f > self.unseen).then_some((u, f, me.mid() - p.expected()))
                    })
                    .max_by(|x, y| x.1.total_cmp(&y.1));
                if let Some((u, _, lag)) = best {
                    let c = out.entry(key(u, v)).or_default();
                    c.count += 1;
                    c.lag_sum += lag;
                    if u < v {
                        c.led_by_first += 1;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::turns::TurnEvent;

    /// Per-hop delays uniform in [0.7, 1.3] s from a fixed pseudo-random sequence.
    pub(crate) fn delays(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            0.7 + 0.6 * ((state >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    /// A star with four arms (hub 0, arms 1–4, arm `i`'s tip `i + 4`) led from its hub, with
    /// delays uniform in [0.7, 1.3] s from a fixed pseudo-random sequence; arm 1's turn is not
    /// seen in the episodes of `missed`.
    fn star_with_arms(episodes: usize, missed: &[usize]) -> (Vec<Episode>, Vec<String>) {
        let mut delay = delays(0x2545_f491_4f6c_dd1d);
        let nodes: Vec<String> = (0..9).map(|i| i.to_string()).collect();
        let mut out = Vec::new();
        for e in 0..episodes {
            let t0 = 20.0 * e as f64;
            let mut times = [t0; 9];
            for arm in 1..=4 {
                times[arm] = t0 + delay();
                times[arm + 4] = times[arm] + delay();
            }
            let mut turns: Vec<TurnEvent> = (0..9)
                .filter(|&d| !(d == 1 && missed.contains(&e)))
                .map(|d| TurnEvent::seen(&nodes[d], times[d]))
                .collect();
            turns.sort_by(|a, b| a.t.total_cmp(&b.t));
            out.push(Episode { turns });
        }
        (out, nodes)
    }

    /// The delay law of these tests: uniform in [0.7, 1.3] s, turn times blurred by 0.05 s.
    fn window_model() -> DelayModel {
        DelayModel {
            lo: 0.7,
            hi: 1.3,
            blur: 0.05,
        }
    }

    #[test]
    fn a_hidden_parent_placed_far_from_its_turn_does_not_sink_its_link() {
        // The chain 0–1–2 led from 0. In a quarter of the manoeuvres 1 turned hidden, and its
        // interval was placed 3.4 s early (a first pass can do that), before the manoeuvre
        // began: 2's lag from it is far past the delay law's tail. Its link to 2 stays likelier
        // than 2 hearing from 0 two hops away, which every other manoeuvre refutes (by 53 nats;
        // with the survival taken at the interval's middle alone, the chain lost by 90).
        let mut delay = delays(0x9e37_79b9_7f4a_7c15);
        let nodes: Vec<String> = (0..3).map(|i| i.to_string()).collect();
        let episodes: Vec<Episode> = (0..24)
            .map(|e| {
                let t0 = 20.0 * e as f64;
                let t1 = t0 + delay();
                let t2 = t1 + delay();
                let mut one = TurnEvent::seen("1", t1);
                if e % 4 == 0 {
                    one.hidden_between = Some([t0 - 3.5, t0 - 3.3]);
                    one.t = t0 - 3.4;
                }
                let mut turns = vec![TurnEvent::seen("0", t0), one, TurnEvent::seen("2", t2)];
                turns.sort_by(|a, b| a.t.total_cmp(&b.t));
                Episode { turns }
            })
            .collect();
        let cascades = Cascades::new(&episodes, &nodes, window_model());
        let chain = cascades.log_posterior(&[(0, 1), (1, 2)]);
        let skip = cascades.log_posterior(&[(0, 1), (0, 2)]);
        assert!(chain > skip + 20.0, "chain {chain:.1}, 2 from 0 {skip:.1}");
    }

    #[test]
    fn a_missed_parent_turn_does_not_make_an_uncle_a_link() {
        let model = window_model();
        let (episodes, nodes) = star_with_arms(24, &[2, 5, 9, 14]);
        let truth: Vec<(usize, usize)> = (1..=4).flat_map(|a| [(0, a), (a, a + 4)]).collect();
        // The uncle: arm 2 to arm 1's tip, which it explains whenever arm 1's turn is missed.
        let uncle = (2, 5);
        let mut start = truth.clone();
        start.push(uncle);

        let without = Cascades::new(&episodes, &nodes, model);
        let kept: Vec<(usize, usize)> = without
            .search(&start, &[], &[], &|_, _| 0.0, &|_, _| 0.0, Cancel::NEVER)
            .unwrap()
            .iter()
            .map(|l| l.0)
            .collect();
        assert!(
            kept.contains(&uncle),
            "without the missed turns put in, the uncle explains them: {kept:?}"
        );

        let mut with = Cascades::new(&episodes, &nodes, model);
        with.impute_missed(&start);
        let found = with
            .search(&start, &[], &[], &|_, _| 0.0, &|_, _| 0.0, Cancel::NEVER)
            .unwrap();
        let kept: Vec<(usize, usize)> = found.iter().map(|l| l.0).collect();
        assert!(!kept.contains(&uncle), "the uncle stays: {found:?}");
        for link in &truth {
            assert!(kept.contains(link), "{link:?} is lost: {found:?}");
        }
        // The missed turns are no evidence of their own, and the link to the drone whose turn
        // was missed still carries every manoeuvre it was seen in.
        let carried = with.carried(&kept);
        assert_eq!(carried[&(1, 5)].count, 24);
        assert_eq!(carried[&(0, 1)].count, 20);
    }

    /// Leader 0; 1 and 2 hear from it; 3 hears from both 1 and 2 (a mesh's second parent), 4
    /// from 1 only (2 is its uncle). Delays uniform in [0.7, 1.3] s per link and manoeuvre;
    /// 2's turn is not seen in the episodes of `missed`.
    fn second_parent_and_uncle(missed: &[usize]) -> (Vec<Episode>, Vec<String>) {
        let mut delay = delays(0x9e37_79b9_7f4a_7c15);
        let nodes: Vec<String> = (0..5).map(|i| i.to_string()).collect();
        let mut episodes = Vec::new();
        for e in 0..30 {
            let t0 = 20.0 * e as f64;
            let (t1, t2) = (t0 + delay(), t0 + delay());
            let t3 = (t1 + delay()).min(t2 + delay());
            let t4 = t1 + delay();
            let mut turns: Vec<TurnEvent> = [t0, t1, t2, t3, t4]
                .iter()
                .enumerate()
                .filter(|&(d, _)| !(d == 2 && missed.contains(&e)))
                .map(|(d, &t)| TurnEvent::seen(&nodes[d], t))
                .collect();
            turns.sort_by(|a, b| a.t.total_cmp(&b.t));
            episodes.push(Episode { turns });
        }
        (episodes, nodes)
    }

    /// The cascades of [`second_parent_and_uncle`] with 2's turns in `missed` put in where the
    /// flood allows, and the links the attribution found (one parent per drone).
    fn second_parent_cascades(missed: &[usize]) -> (Cascades, [(usize, usize); 4]) {
        let (episodes, nodes) = second_parent_and_uncle(missed);
        let model = window_model();
        let start = [(0, 1), (0, 2), (1, 3), (1, 4)];
        let mut cascades = Cascades::new(&episodes, &nodes, model);
        cascades.impute_missed(&start);
        (cascades, start)
    }

    /// The search from one parent per drone, with 2's turns in `missed` put in where the flood
    /// allows: the second parent 2–3 is added, the uncle 2–4 is not, and no link is lost.
    fn second_parent_kept_and_uncle_refused(missed: &[usize]) {
        let (cascades, start) = second_parent_cascades(missed);
        let found = cascades
            .search(
                &start,
                &[(2, 3), (2, 4)],
                &[],
                &|_, _| 0.0,
                &|_, _| 0.0,
                Cancel::NEVER,
            )
            .unwrap();
        let kept: Vec<(usize, usize)> = found.iter().map(|l| l.0).collect();
        assert!(
            kept.contains(&(2, 3)),
            "the second parent is missing: {found:?}"
        );
        assert!(!kept.contains(&(2, 4)), "the uncle is a link: {found:?}");
        for link in start {
            assert!(kept.contains(&link), "{link:?} is lost: {found:?}");
        }
    }

    #[test]
    fn a_second_parent_is_added_and_an_uncle_is_not() {
        second_parent_kept_and_uncle_refused(&[]);
    }

    #[test]
    fn a_margin_keeps_out_a_link_whose_evidence_falls_short_of_it_and_its_weight_is_the_posterior()
    {
        let (cascades, start) = second_parent_cascades(&[]);
        let adj = adjacency(5, &start);
        // The second parent's posterior log-odds with the flat prior.
        let evidence = cascades.toggle_gain(&adj, 2, 3) + cascades.link_log_odds();
        assert!(evidence > 1.0, "{evidence}");
        let search = |margin: f64| {
            cascades
                .search(
                    &start,
                    &[(2, 3)],
                    &[],
                    &|_, _| 0.0,
                    &|a, b| if (a, b) == (2, 3) { margin } else { 0.0 },
                    Cancel::NEVER,
                )
                .unwrap()
        };
        let below = search(0.5 * evidence);
        let weight = below.iter().find(|l| l.0 == (2, 3)).map(|l| l.1);
        // Kept, and weighed by its posterior without the margin.
        assert!(
            weight.is_some_and(|w| (w - sigmoid(evidence)).abs() < 1e-9),
            "{below:?}"
        );
        let above = search(2.0 * evidence);
        assert!(above.iter().all(|l| l.0 != (2, 3)), "{above:?}");
        assert_eq!(above.len(), start.len(), "{above:?}");
    }

    #[test]
    fn a_link_moves_its_end_to_a_parent_that_times_as_well_and_flies_nearer() {
        // Leader 0; drones 1 and 2 turn together a hop later; 3 turns late in the window after
        // both, so the timing cannot say which is its parent, and both at once would have
        // reached it sooner (survival evidence). Started from 1–3, with 2 the nearer, the
        // search moves 3 to 2: adding 2–3 first gives 3 two parents, removing 1–3 first
        // leaves it without one.
        let mut delay = delays(11);
        let nodes: Vec<String> = (0..4).map(|i| i.to_string()).collect();
        let episodes: Vec<Episode> = (0..20)
            .map(|e| {
                let t0 = 10.0 * e as f64;
                let t1 = t0 + delay();
                let t3 = t1 + 1.22 + 0.02 * (e % 3) as f64;
                let turns = [t0, t1, t1, t3]
                    .iter()
                    .enumerate()
                    .map(|(d, &t)| TurnEvent::seen(&nodes[d], t))
                    .collect();
                Episode { turns }
            })
            .collect();
        let model = window_model();
        let cascades = Cascades::new(&episodes, &nodes, model);
        let start = [(0, 1), (0, 2), (1, 3)];
        let near = |a: usize, b: usize| match (a, b) {
            (2, 3) => 3.0,
            (1, 3) => -1.0,
            _ => 0.0,
        };
        let found = cascades
            .search(&start, &[(2, 3)], &[], &near, &|_, _| 0.0, Cancel::NEVER)
            .unwrap();
        let kept: Vec<(usize, usize)> = found.iter().map(|l| l.0).collect();
        assert_eq!(kept, vec![(0, 1), (0, 2), (2, 3)], "{found:?}");
        // Both at once is what the timing refutes: with 2–3 added beside 1–3 it loses.
        let adj = adjacency(4, &start);
        assert!(cascades.toggle_gain(&adj, 2, 3) + 3.0 + cascades.link_log_odds() < 0.0);
    }

    /// Leader 0 (or, with `rotate`, each of 0, 1 and 2 in turn); drones 1 and 2 turn together
    /// a hop after the leader; 3 hears from 1 only. 1's turn is missed in every sixth
    /// manoeuvre.
    fn missed_neighbour_of_the_leader(rotate: bool) -> (Vec<Episode>, Vec<String>) {
        let mut delay = delays(7);
        let nodes: Vec<String> = (0..4).map(|i| i.to_string()).collect();
        let episodes = (0..24)
            .map(|e| {
                let t0 = 10.0 * e as f64;
                let hop = delay();
                let mut times = [t0, t0 + hop, t0 + hop, t0 + hop + delay()];
                if rotate && e % 3 != 0 {
                    // 1 or 2 starts; the other two hear from it.
                    let lead = e % 3;
                    times = [t0 + hop, t0 + hop, t0 + hop, times[3]];
                    times[lead] = t0;
                    times[3] = times[1] + delay();
                }
                let mut turns: Vec<TurnEvent> = (0..4)
                    .filter(|&d| !(d == 1 && e % 6 == 1))
                    .map(|d| TurnEvent::seen(&nodes[d], times[d]))
                    .collect();
                turns.sort_by(|a, b| a.t.total_cmp(&b.t));
                Episode { turns }
            })
            .collect();
        (episodes, nodes)
    }

    #[test]
    fn a_missed_neighbour_of_the_one_leader_turned_a_hop_after_it_and_keeps_its_follower() {
        // The attribution gave 3 to 2, which turned with 1 in every manoeuvre and was seen where
        // 1 was not; 1 flies nearer (3 nats of distance evidence). A seen 2 fits 3's turns
        // better than a missed 1 whose time is only known to a hop's window (2.2 nats over the
        // four manoeuvres); had 1's missed turns been as likely a hop before the leader's as a
        // hop after (the manoeuvre begun at 1, unseen), the window would be two hops long and
        // 2 would gain 5.7 nats there, more than the distance says. But 0 started every
        // manoeuvre it was seen in.
        let (episodes, nodes) = missed_neighbour_of_the_leader(false);
        let start = [(0, 1), (0, 2), (2, 3)];
        let mut cascades = Cascades::new(&episodes, &nodes, window_model());
        cascades.impute_missed(&start);
        let near = |a: usize, b: usize| match (a, b) {
            (1, 3) => 1.5,
            (2, 3) => -1.5,
            _ => 0.0,
        };
        let found = cascades
            .search(&start, &[(1, 3)], &[], &near, &|_, _| 0.0, Cancel::NEVER)
            .unwrap();
        let kept: Vec<(usize, usize)> = found.iter().map(|l| l.0).collect();
        assert_eq!(kept, vec![(0, 1), (0, 2), (1, 3)], "{found:?}");
        // The missed turns: a hop after the leader, with a small chance of earlier.
        let missed: Vec<Turn> = (cascades.episodes.iter().flatten())
            .filter(|t| !t.seen)
            .copied()
            .collect();
        assert_eq!(missed.len(), 4);
        for (t, e) in missed.iter().zip((1..24).step_by(6)) {
            let t0 = 10.0 * e as f64;
            assert!((t.lo - (t0 + 0.7)).abs() < 1e-9 && t.early < t0, "{t:?}");
            assert!(t.early_share < 0.1, "{t:?}");
        }

        // Where the drones take turns starting, a missed neighbour of the first seen turner
        // may well have started the manoeuvre itself.
        let (episodes, nodes) = missed_neighbour_of_the_leader(true);
        let mut cascades = Cascades::new(&episodes, &nodes, window_model());
        cascades.impute_missed(&[(0, 1), (0, 2), (1, 2), (1, 3)]);
        let missed: Vec<&Turn> = (cascades.episodes.iter().flatten())
            .filter(|t| !t.seen)
            .collect();
        assert_eq!(missed.len(), 4);
        for t in missed {
            assert!((0.3..0.7).contains(&t.early_share), "{t:?}");
        }
    }

    #[test]
    fn a_second_parent_whose_turn_was_missed_is_still_added() {
        // 2's turn missed in a third of the manoeuvres: its time there is no evidence against
        // the link to 3 (taken at the middle of the interval the flood allows, a hop before
        // the leader's turn, it would refuse the link).
        second_parent_kept_and_uncle_refused(&(0..30).filter(|e| e % 3 == 1).collect::<Vec<_>>());
    }
}
