//! The prefix tree of a re-fill's windows: every distinct (position, prefix) is one node, so
//! rows that share a prefix share its keys and values (as LLM serving's prefix caching does).

use crate::Token;
use std::collections::HashMap;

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

    /// The levels cut into stretches that one pass can compute: a stretch starts at a level
    /// (which may branch from the one above) and, with `multi_token`, takes in every following
    /// level that continues its nodes in place. Without `multi_token` every level is its own
    /// stretch (one cached step each).
    pub fn segments(&self, multi_token: bool) -> Vec<std::ops::Range<usize>> {
        let mut out: Vec<std::ops::Range<usize>> = Vec::new();
        for (i, level) in self.levels.iter().enumerate() {
            match out.last_mut() {
                Some(last)
                    if multi_token
                        && level.continues_in_place(self.levels[i - 1].parents.len()) =>
                {
                    last.end = i + 1
                }
                _ => out.push(i..i + 1),
            }
        }
        out
    }

    /// What computing the tree costs, in cached row-steps: a node computed by a single-level
    /// step counts 1, a node inside a multi-token pass `extend_token`.
    pub fn cached_cost(&self, multi_token: bool, extend_token: f64) -> f64 {
        self.segments(multi_token)
            .into_iter()
            .map(|seg| {
                let nodes: usize = self.levels[seg.clone()]
                    .iter()
                    .map(|l| l.parents.len())
                    .sum();
                if seg.len() > 1 {
                    extend_token * nodes as f64
                } else {
                    nodes as f64
                }
            })
            .sum()
    }

    /// The tokens each node of a stretch's levels appends, one row per node (nodes continue in
    /// place within a stretch, so node `j` of every level is one path).
    pub fn segment_tokens(&self, segment: std::ops::Range<usize>) -> Vec<Vec<Token>> {
        let levels = &self.levels[segment];
        (0..levels[0].tokens.len())
            .map(|j| levels.iter().map(|l| l.tokens[j]).collect())
            .collect()
    }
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

    #[test]
    fn unbranched_levels_join_one_segment() {
        // Written out by hand: a b | c d e / a b | f d e: the tree branches at position 2 only,
        // so positions 2..5 are one stretch (c d e and f d e as two rows) with multi-token
        // passes, and three one-level stretches without.
        let w: [&[Token]; 2] = [&[0, 1, 2, 3, 4], &[0, 1, 5, 3, 4]];
        let tree = PrefixTree::new(&w);
        assert_eq!(tree.segments(true), vec![0..3]);
        assert_eq!(tree.segments(false), vec![0..1, 1..2, 2..3]);
        assert_eq!(
            tree.segment_tokens(0..3),
            vec![vec![2, 3, 4], vec![5, 3, 4]]
        );
        // A second branch at position 3 of the second path starts a new stretch there.
        let w: [&[Token]; 3] = [&[0, 1, 2, 3, 4], &[0, 1, 5, 3, 4], &[0, 1, 5, 6, 4]];
        let tree = PrefixTree::new(&w);
        assert_eq!(tree.segments(true), vec![0..1, 1..3]);
        assert_eq!(
            tree.segment_tokens(1..3),
            vec![vec![3, 4], vec![3, 4], vec![6, 4]]
        );
        // Costs: 2 nodes in a one-level step, then 3 + 3 nodes in a two-level pass.
        assert_eq!(tree.cached_cost(true, 0.5), 2.0 + 0.5 * 6.0);
        assert_eq!(tree.cached_cost(false, 0.5), 8.0);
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
