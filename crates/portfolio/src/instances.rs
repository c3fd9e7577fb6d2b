//! Random beam-tree instances: token sequences grown the way a Trajectory Transformer planner
//! grows them, with returns and stds attached. Tests and benchmarks use them so that the
//! similarity structure (siblings share most tokens, cousins fewer) is the one PBS meets.

use crate::{smc_matrix, PortfolioProblem, ProblemError, SimilarityError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Shape of a beam tree. Every step keeps `ceil(candidates / expand)` beams from the previous
/// population and expands each into `expand` children (the last beam may get fewer), each
/// child appending one transition of `transition_len` tokens.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamTree {
    /// Candidates per step `N`.
    pub candidates: usize,
    /// Transitions appended (planning depth reached).
    pub transitions: usize,
    /// Tokens per transition `D` (25 for HalfCheetah in TT).
    pub transition_len: usize,
    /// Vocabulary (bins per dimension).
    pub vocab: u32,
    /// Children per beam.
    pub expand: usize,
    /// Probability that a child's token equals its parent's preferred token at that position
    /// (greedy observations make siblings agree on most tokens).
    pub copy_prob: f64,
    /// Keep beams by sampling with replacement (as PBS prunes), which creates duplicate
    /// candidates; otherwise without replacement.
    pub with_replacement: bool,
}

impl Default for BeamTree {
    fn default() -> Self {
        Self {
            candidates: 64,
            transitions: 3,
            transition_len: 25,
            vocab: 100,
            expand: 2,
            copy_prob: 0.7,
            with_replacement: false,
        }
    }
}

/// One decoding step of a tree: which earlier candidate each child extends, and its tokens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TreeStep {
    /// Parent index into the previous step's candidates (all 0 at the first step).
    pub parents: Vec<usize>,
    /// One block of `transition_len` tokens per child.
    pub tokens: Vec<Vec<u32>>,
}

impl TreeStep {
    /// The token blocks as slices, the form [`crate::SimilarityTracker::extend`] takes.
    pub fn token_slices(&self) -> Vec<&[u32]> {
        self.tokens.iter().map(|t| t.as_slice()).collect()
    }
}

impl BeamTree {
    /// The steps of one random tree, reproducible from `seed`.
    pub fn steps(&self, seed: u64) -> Vec<TreeStep> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = self.candidates;
        let expand = self.expand.max(1);
        let mut population = 1;
        let mut steps = Vec::with_capacity(self.transitions);
        for _ in 0..self.transitions {
            let beams = n.div_ceil(expand);
            let kept: Vec<usize> = if population == 1 {
                vec![0; beams]
            } else if self.with_replacement || population < beams {
                (0..beams)
                    .map(|_| rng.random_range(0..population))
                    .collect()
            } else {
                rand::seq::index::sample(&mut rng, population, beams).into_vec()
            };
            let mut parents = Vec::with_capacity(n);
            let mut tokens = Vec::with_capacity(n);
            for &beam in &kept {
                let preferred: Vec<u32> = (0..self.transition_len)
                    .map(|_| rng.random_range(0..self.vocab))
                    .collect();
                for _ in 0..expand {
                    if parents.len() == n {
                        break;
                    }
                    parents.push(beam);
                    tokens.push(
                        preferred
                            .iter()
                            .map(|&p| {
                                if rng.random_bool(self.copy_prob) {
                                    p
                                } else {
                                    rng.random_range(0..self.vocab)
                                }
                            })
                            .collect(),
                    );
                }
            }
            population = n;
            steps.push(TreeStep { parents, tokens });
        }
        steps
    }

    /// The full sequences after replaying `steps`.
    pub fn sequences(steps: &[TreeStep]) -> Vec<Vec<u32>> {
        let mut seqs: Vec<Vec<u32>> = vec![Vec::new()];
        for step in steps {
            seqs = step
                .parents
                .iter()
                .zip(&step.tokens)
                .map(|(&p, t)| seqs[p].iter().chain(t).copied().collect())
                .collect();
        }
        seqs
    }

    /// A portfolio problem on the final candidates of a random tree: `S` from their tokens,
    /// `mu` correlated with the tokens (similar candidates have similar returns, as in a real
    /// model) plus noise, stds uniform in `[0.05, 0.6]` (the scale of the paper's example).
    pub fn problem(
        &self,
        seed: u64,
        delta: f64,
        alpha: f64,
    ) -> Result<PortfolioProblem, InstanceError> {
        let steps = self.steps(seed);
        let seqs = Self::sequences(&steps);
        let refs: Vec<&[u32]> = seqs.iter().map(|s| s.as_slice()).collect();
        let s = smc_matrix(&refs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let vocab = f64::from(self.vocab.max(1));
        let mu = seqs
            .iter()
            .map(|seq| {
                let mean = seq.iter().map(|&t| f64::from(t)).sum::<f64>()
                    / (seq.len().max(1) as f64 * vocab);
                2.0 * mean + 0.2 * (rng.random::<f64>() - 0.5)
            })
            .collect();
        let u = (0..seqs.len())
            .map(|_| 0.05 + 0.55 * rng.random::<f64>())
            .collect();
        Ok(PortfolioProblem::new(mu, u, s, delta, alpha)?)
    }
}

/// Why an instance could not be generated (only reachable with a degenerate configuration).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InstanceError {
    /// The similarity matrix could not be built.
    #[error(transparent)]
    Similarity(#[from] SimilarityError),
    /// The problem was rejected.
    #[error(transparent)]
    Problem(#[from] ProblemError),
}
