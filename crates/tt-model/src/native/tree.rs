//! The beams' keys and values as a tree of segments: a segment is a run of window positions
//! that a set of beams shares, stored once; a beam's cache is the chain of segments from the
//! root to its leaf. A re-fill builds the tree of the new windows (a radix tree: every
//! distinct prefix once, unbranched runs merged); a one-token step appends to a leaf in place
//! when only one beam continues it, and branches a one-token segment otherwise.

use crate::Token;

/// A run of window positions `pos0 .. pos0 + tokens.len()` below `parent`.
pub(crate) struct Segment {
    pub parent: Option<usize>,
    pub pos0: usize,
    pub tokens: Vec<Token>,
    /// Per layer, the keys of the computed tokens, token-major `[len, E]`.
    pub keys: Vec<Vec<f32>>,
    /// Per layer, the values, as the keys.
    pub values: Vec<Vec<f32>>,
    /// Segments that continue this one.
    pub children: usize,
}

/// All segments of the current window (cleared at every re-fill).
pub(crate) struct Tree {
    pub segs: Vec<Segment>,
    layers: usize,
}

/// The segments of a re-fill: by depth in the tree (a wave's parents are all in earlier
/// waves), and the leaf each window ends at.
pub(crate) struct Built {
    pub waves: Vec<Vec<usize>>,
    pub leaf_of_window: Vec<usize>,
}

impl Tree {
    /// An empty tree for a model of `layers` layers.
    pub fn new(layers: usize) -> Self {
        Self {
            segs: Vec::new(),
            layers,
        }
    }

    /// A new segment below `parent` whose first token is at window position `pos0`.
    pub fn add(&mut self, parent: Option<usize>, pos0: usize, tokens: Vec<Token>) -> usize {
        if let Some(p) = parent {
            self.segs[p].children += 1;
        }
        self.segs.push(Segment {
            parent,
            pos0,
            tokens,
            keys: vec![Vec::new(); self.layers],
            values: vec![Vec::new(); self.layers],
            children: 0,
        });
        self.segs.len() - 1
    }

    /// The segments above `seg`, its parent first (no allocation).
    pub fn above(&self, seg: usize) -> impl Iterator<Item = usize> + '_ {
        std::iter::successors(self.segs[seg].parent, move |&s| self.segs[s].parent)
    }

    /// The segments above `seg`, root first.
    #[cfg(test)]
    pub fn ancestors(&self, seg: usize) -> Vec<usize> {
        let mut chain = Vec::new();
        let mut at = self.segs[seg].parent;
        while let Some(s) = at {
            chain.push(s);
            at = self.segs[s].parent;
        }
        chain.reverse();
        chain
    }

    /// Replaces the tree by the radix tree of `windows` (non-empty, equal lengths). Segments
    /// are numbered in the order of the first window that reaches them, so the tree depends
    /// on the windows only.
    pub fn build(&mut self, windows: &[&[Token]]) -> Built {
        self.segs.clear();
        let t = windows[0].len();
        let mut built = Built {
            waves: Vec::new(),
            leaf_of_window: vec![0; windows.len()],
        };
        // (parent, depth in tokens, wave, windows of the group)
        let mut groups: std::collections::VecDeque<(Option<usize>, usize, usize, Vec<usize>)> =
            [(None, 0, 0, (0..windows.len()).collect())].into();
        while let Some((parent, depth, wave, members)) = groups.pop_front() {
            let first = windows[members[0]];
            let mut end = depth;
            while end < t && members.iter().all(|&m| windows[m][end] == first[end]) {
                end += 1;
            }
            let (parent, wave) = if end > depth {
                let seg = self.add(parent, depth, first[depth..end].to_vec());
                if built.waves.len() <= wave {
                    built.waves.resize(wave + 1, Vec::new());
                }
                built.waves[wave].push(seg);
                (Some(seg), wave + 1)
            } else {
                (parent, wave)
            };
            if end == t {
                let leaf = parent.expect("windows are non-empty");
                for &m in &members {
                    built.leaf_of_window[m] = leaf;
                }
                continue;
            }
            let mut split: Vec<(Token, Vec<usize>)> = Vec::new();
            for &m in &members {
                let tok = windows[m][end];
                match split.iter_mut().find(|(k, _)| *k == tok) {
                    Some((_, g)) => g.push(m),
                    None => split.push((tok, vec![m])),
                }
            }
            for (_, g) in split {
                groups.push_back((parent, end, wave, g));
            }
        }
        built
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_share_their_prefixes_once() {
        let w: Vec<Vec<Token>> = vec![
            vec![1, 2, 3, 4],
            vec![1, 2, 5, 6],
            vec![1, 2, 3, 7],
            vec![1, 2, 3, 4],
        ];
        let windows: Vec<&[Token]> = w.iter().map(|x| &x[..]).collect();
        let mut tree = Tree::new(1);
        let b = tree.build(&windows);
        // [1 2] -> {[3] -> {[4], [7]}, [5 6]}
        assert_eq!(tree.segs.len(), 5);
        assert_eq!(tree.segs[0].tokens, vec![1, 2]);
        assert_eq!(b.waves, vec![vec![0], vec![1, 2], vec![3, 4]]);
        assert_eq!(b.leaf_of_window[0], b.leaf_of_window[3]);
        for (i, win) in w.iter().enumerate() {
            let leaf = b.leaf_of_window[i];
            let mut got: Vec<Token> = Vec::new();
            for s in tree.ancestors(leaf).into_iter().chain([leaf]) {
                assert_eq!(tree.segs[s].pos0, got.len());
                got.extend(&tree.segs[s].tokens);
            }
            assert_eq!(&got, win, "window {i} is its chain of segments");
        }
    }

    #[test]
    fn windows_without_a_common_first_token_have_several_roots() {
        let w: Vec<Vec<Token>> = vec![vec![1, 2], vec![3, 2]];
        let windows: Vec<&[Token]> = w.iter().map(|x| &x[..]).collect();
        let mut tree = Tree::new(1);
        let b = tree.build(&windows);
        assert_eq!(b.waves, vec![vec![0, 1]]);
        assert!(tree.segs.iter().all(|s| s.parent.is_none()));
    }
}
