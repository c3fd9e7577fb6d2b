//! The prefix tree of a re-fill's windows: every distinct (position, prefix) is one node, so
//! rows that share a prefix share its keys and values (as LLM serving's prefix caching does).

use crate::Token;
use std::collections::HashMap;
use std::ops::Range;

/// One depth of the tree: the nodes whose prefixes end at this position.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Level {
    /// Parent of each node, an index into the previous level's nodes (the root level has one
    /// node, the shared prefix).
    pub parents: Vec<usize>,
    /// The token each node appends to its parent's prefix.
    pub tokens: Vec<Token>,
}

impl Level {
    /// Whether every node continues the node of the same index above it (no branching), so
    /// the cache rows stay where they are.
    pub fn continues_in_place(&self, above: usize) -> bool {
        self.parents.len() == above && self.parents.iter().enumerate().all(|(i, &p)| i == p)
    }
}

/// The prefix tree below the prefix that all windows share.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PrefixTree {
    /// Length of the prefix common to all windows (the root).
    pub shared: usize,
    /// Levels for positions `shared..t`, in order.
    pub levels: Vec<Level>,
    /// Node of the last level that each window ends at.
    pub leaf_of_window: Vec<usize>,
}

/// Length of the longest prefix common to all `windows` (non-empty).
fn common_prefix(windows: &[&[Token]]) -> usize {
    let first = windows[0];
    windows[1..].iter().fold(first.len(), |p, w| {
        first[..p]
            .iter()
            .zip(w.iter())
            .take_while(|(a, b)| a == b)
            .count()
    })
}

impl PrefixTree {
    /// The tree of `windows` (non-empty, equal lengths) below their common prefix. Nodes of a
    /// level are numbered in the order of the first window that reaches them, so the tree
    /// depends on the windows only.
    pub fn new(windows: &[&[Token]]) -> Self {
        let t = windows[0].len();
        let shared = common_prefix(windows);
        let mut node = vec![0usize; windows.len()];
        let mut levels = Vec::with_capacity(t - shared);
        let mut ids: HashMap<(usize, Token), usize> = HashMap::with_capacity(windows.len());
        for pos in shared..t {
            ids.clear();
            let mut level = Level {
                parents: Vec::new(),
                tokens: Vec::new(),
            };
            for (n, w) in node.iter_mut().zip(windows) {
                let key = (*n, w[pos]);
                let next = level.parents.len();
                let id = *ids.entry(key).or_insert(next);
                if id == next {
                    level.parents.push(key.0);
                    level.tokens.push(key.1);
                }
                *n = id;
            }
            levels.push(level);
        }
        Self {
            shared,
            levels,
            leaf_of_window: node,
        }
    }

    /// Row-steps the tree costs as cached steps: one per node below the root.
    pub fn nodes(&self) -> usize {
        self.levels.iter().map(|l| l.parents.len()).sum()
    }

    /// Cost, in cached row-steps, of computing the tree one level at a time (one cached step
    /// per level and node: the path without the extend graph).
    pub fn stepwise_cost(&self) -> f64 {
        self.nodes() as f64
    }

    /// The tree cut into stretches for multi-token passes, chosen to minimise `costs` (a
    /// function of the tree only, so the same windows always run the same passes), and that
    /// minimum. A stretch `a..b` computes the nodes of level `b - 1` in one pass of `b - a`
    /// tokens each, from their ancestors at level `a - 1` (the root for `a = 0`), whose cache
    /// rows are copied first unless every level of the stretch continues its nodes in place.
    /// Shared prefixes inside a stretch are computed once per node of its last level: longer
    /// stretches trade repeated rows for fewer runtime calls and copies.
    pub fn stretches(&self, costs: &StretchCosts) -> (Vec<Range<usize>>, f64) {
        let n = self.levels.len();
        let nodes = |i: usize| self.levels[i].parents.len();
        // in_place[i]: level i continues the nodes of the level above in place.
        let mut broken = vec![0usize; n + 1];
        for i in 0..n {
            let above = if i == 0 { 1 } else { nodes(i - 1) };
            let moved = !self.levels[i].continues_in_place(above);
            broken[i + 1] = broken[i] + usize::from(moved);
        }
        let cost = |a: usize, b: usize| -> f64 {
            let rows = nodes(b - 1) as f64;
            let t = (b - a) as f64;
            let compute = if b - a == 1 {
                rows * costs.step
            } else {
                rows * t * costs.token
            };
            let copy = if broken[b] - broken[a] > 0 {
                rows * (self.shared + a) as f64 * costs.copy
            } else {
                0.0
            };
            compute + copy + costs.call
        };
        let mut best = vec![f64::INFINITY; n + 1];
        let mut from = vec![0usize; n + 1];
        best[0] = 0.0;
        for b in 1..=n {
            for a in 0..b {
                let c = best[a] + cost(a, b);
                if c < best[b] {
                    best[b] = c;
                    from[b] = a;
                }
            }
        }
        let mut cuts = Vec::new();
        let mut b = n;
        while b > 0 {
            cuts.push(from[b]..b);
            b = from[b];
        }
        cuts.reverse();
        (cuts, best[n])
    }

    /// For the stretch `segment`: the ancestor of each node of its last level at the level
    /// above it (an index into that level's nodes; 0, the root, above level 0), and the tokens
    /// each such node appends from there, one row per node.
    pub fn stretch_rows(&self, segment: Range<usize>) -> (Vec<usize>, Vec<Vec<Token>>) {
        let last = segment.end - 1;
        let count = self.levels[last].parents.len();
        let mut ancestors: Vec<usize> = (0..count).collect();
        let mut rows: Vec<Vec<Token>> = vec![Vec::with_capacity(segment.len()); count];
        for level in self.levels[segment].iter().rev() {
            for (row, node) in rows.iter_mut().zip(ancestors.iter_mut()) {
                row.push(level.tokens[*node]);
                *node = level.parents[*node];
            }
        }
        for row in &mut rows {
            row.reverse();
        }
        (ancestors, rows)
    }
}

/// What the passes of a re-fill cost, in forward-pass row-tokens: fixed figures (measured once,
/// `docs/model-performance.md`), never timings, so the plan depends on the windows only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StretchCosts {
    /// A row of a one-token cached step.
    pub step: f64,
    /// A row-token of a multi-token cached pass.
    pub token: f64,
    /// One runtime call, whatever its size.
    pub call: f64,
    /// Copying one position of one cache row (every layer's keys and values).
    pub copy: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nodes_are_the_distinct_prefixes() {
        // Windows written out by hand: a b c d / a b c e / a b f d / a b c d (a duplicate).
        let w: [&[Token]; 4] = [&[0, 1, 2, 3], &[0, 1, 2, 4], &[0, 1, 5, 3], &[0, 1, 2, 3]];
        let tree = PrefixTree::new(&w);
        assert_eq!(tree.shared, 2);
        assert_eq!(
            tree.levels,
            vec![
                Level {
                    parents: vec![0, 0],
                    tokens: vec![2, 5]
                },
                Level {
                    parents: vec![0, 0, 1],
                    tokens: vec![3, 4, 3]
                },
            ]
        );
        assert_eq!(tree.leaf_of_window, vec![0, 1, 2, 0]);
        assert_eq!(tree.nodes(), 5);
        // Counted independently: the distinct prefixes of lengths 3 and 4.
        for (depth, level) in tree.levels.iter().enumerate() {
            let len = tree.shared + depth + 1;
            let distinct: std::collections::HashSet<&[Token]> =
                w.iter().map(|x| &x[..len]).collect();
            assert_eq!(level.parents.len(), distinct.len());
        }
    }

    /// Costs where only calls count: the fewest passes win.
    const CALLS: StretchCosts = StretchCosts {
        step: 0.0,
        token: 0.0,
        call: 1.0,
        copy: 0.0,
    };
    /// Costs where only rows count: one level per pass, each node once.
    const ROWS: StretchCosts = StretchCosts {
        step: 1.0,
        token: 1.0,
        call: 0.0,
        copy: 0.0,
    };

    #[test]
    fn stretches_trade_rows_for_calls() {
        // Written out by hand: a b | c d e / a b | f d e / a b | f g e.
        let w: [&[Token]; 3] = [&[0, 1, 2, 3, 4], &[0, 1, 5, 3, 4], &[0, 1, 5, 6, 4]];
        let tree = PrefixTree::new(&w);
        // Only calls count: one pass of three tokens for the three leaves.
        let (cuts, cost) = tree.stretches(&CALLS);
        assert_eq!((cuts.len(), cuts[0].clone(), cost), (1, 0..3, 1.0));
        let (ancestors, rows) = tree.stretch_rows(0..3);
        assert_eq!(ancestors, vec![0, 0, 0]);
        assert_eq!(rows, vec![vec![2, 3, 4], vec![5, 3, 4], vec![5, 6, 4]]);
        // Only rows count: every node once (2 + 3 + 3 = 8 rows).
        let (_, cost) = tree.stretches(&ROWS);
        assert_eq!(cost, 8.0);
        assert_eq!(tree.stepwise_cost(), 8.0);
        // A stretch below a branch: the nodes of level 2 from their ancestors at level 0.
        let (ancestors, rows) = tree.stretch_rows(1..3);
        assert_eq!(ancestors, vec![0, 1, 1]);
        assert_eq!(rows, vec![vec![3, 4], vec![3, 4], vec![6, 4]]);
    }

    #[test]
    fn copies_are_charged_only_where_rows_move() {
        // Two paths that branch at the first level below the root and never again: one pass
        // over both (rows copied once from the root) beats any cut, under every cost.
        let w: [&[Token]; 2] = [&[0, 1, 2, 3, 4], &[0, 1, 5, 3, 4]];
        let tree = PrefixTree::new(&w);
        let costs = StretchCosts {
            step: 2.5,
            token: 1.0,
            call: 4.0,
            copy: 0.5,
        };
        let (cuts, cost) = tree.stretches(&costs);
        assert_eq!((cuts.len(), cuts[0].clone()), (1, 0..3));
        // 2 rows x 3 tokens + one call + 2 rows x 2 positions copied.
        assert_eq!(cost, 6.0 + 4.0 + 2.0);
    }

    #[test]
    fn identical_windows_share_everything() {
        let w: [&[Token]; 3] = [&[7, 8, 9], &[7, 8, 9], &[7, 8, 9]];
        let tree = PrefixTree::new(&w);
        assert_eq!(tree.shared, 3);
        assert!(tree.levels.is_empty());
        assert_eq!(tree.leaf_of_window, vec![0, 0, 0]);
    }

    #[test]
    fn in_place_levels_are_recognised() {
        let l = Level {
            parents: vec![0, 1, 2],
            tokens: vec![1, 1, 1],
        };
        assert!(l.continues_in_place(3));
        assert!(!l.continues_in_place(4));
        let branching = Level {
            parents: vec![0, 0, 1],
            tokens: vec![1, 2, 1],
        };
        assert!(!branching.continues_in_place(2));
    }
}
