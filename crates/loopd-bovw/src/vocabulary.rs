//! Hierarchical k-majority vocabulary tree with tf-idf weights (DBoW2 `TemplatedVocabulary`
//! with `FORB`, weighting `TF_IDF`, scoring `L1_NORM`).
//!
//! * Build: the root holds all training descriptors; a node at depth `< L` with more than one
//!   descriptor is split by [`crate::kmajority::cluster`] into at most `k` children; leaves are
//!   the words, numbered in node order.
//! * Word of a descriptor: greedy descent, at each node to the child with the smallest Hamming
//!   distance (ties: first child).
//! * Weight of word `w`: `idf(w) = ln(N / N_w)`, `N` training images, `N_w` of them containing
//!   `w` after descent; 0 for words no training image reaches (DBoW2).
//! * Image vector: `v_w = Σ_{features f → w} idf(w)`, words with weight 0 dropped, then
//!   `v / ‖v‖₁` (with L1 normalisation tf-idf is `n_w/n · idf(w)` up to the common factor).

use std::collections::HashSet;
use std::io::Write;
use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::info;

use crate::BovwError;
use crate::bow::BowVector;
use crate::kmajority;
use crate::orb::{Descriptor, hamming};

/// Build parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VocabularyParams {
    /// Branching factor `k` (DBoW2 default 10).
    pub k: usize,
    /// Depth `L` (DBoW2 default 5): at most `k^L` words.
    pub levels: usize,
    /// Cap on k-majority iterations per split (DBoW2 iterates to convergence).
    pub max_iters: usize,
    /// Seed of the k-means++ draws.
    pub seed: u64,
}

impl Default for VocabularyParams {
    fn default() -> Self {
        Self {
            k: 10,
            levels: 5,
            max_iters: 100,
            seed: 0,
        }
    }
}

/// One tree node. Children of a node are contiguous: `first_child .. first_child + n_children`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Node {
    pub descriptor: Descriptor,
    pub first_child: u32,
    pub n_children: u32,
    /// Word id for leaves, `u32::MAX` for inner nodes.
    pub word: u32,
    /// idf weight (leaves only).
    pub weight: f64,
}

/// A trained vocabulary.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    k: usize,
    levels: usize,
    nodes: Vec<Node>,
    /// Node index of each word.
    words: Vec<u32>,
}

const MAGIC: &[u8; 8] = b"LOOPDBOW";
const VERSION: u32 = 1;
const NODE_BYTES: usize = 32 + 4 + 4 + 4 + 8;

impl Vocabulary {
    /// Builds the tree from the descriptors of `images` (one list per training image) and sets
    /// the idf weights from the same images.
    pub fn build(images: &[Vec<Descriptor>], params: VocabularyParams) -> Result<Self, BovwError> {
        if params.k < 2 || params.levels < 1 {
            return Err(BovwError::Params(format!(
                "vocabulary needs k ≥ 2 and levels ≥ 1, got k = {}, levels = {}",
                params.k, params.levels
            )));
        }
        let descs: Vec<Descriptor> = images.iter().flatten().copied().collect();
        if descs.is_empty() {
            return Err(BovwError::EmptyTraining);
        }
        info!(
            images = images.len(),
            descriptors = descs.len(),
            k = params.k,
            levels = params.levels,
            "building vocabulary"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let mut nodes = vec![Node {
            descriptor: [0; 32],
            first_child: 0,
            n_children: 0,
            word: u32::MAX,
            weight: 0.0,
        }];
        let all: Vec<usize> = (0..descs.len()).collect();
        grow(&descs, &mut nodes, 0, &all, 0, &params, &mut rng);
        let mut words = Vec::new();
        for (i, n) in nodes.iter_mut().enumerate() {
            if n.n_children == 0 {
                n.word = words.len() as u32;
                words.push(i as u32);
            }
        }
        let mut voc = Self {
            k: params.k,
            levels: params.levels,
            nodes,
            words,
        };
        voc.set_idf(images);
        info!(words = voc.words.len(), "vocabulary built");
        Ok(voc)
    }

    /// `idf(w) = ln(N / N_w)` over `images`.
    pub fn set_idf(&mut self, images: &[Vec<Descriptor>]) {
        let mut counts = vec![0u32; self.words.len()];
        for img in images {
            let seen: HashSet<u32> = img.iter().map(|d| self.word_of(d)).collect();
            for w in seen {
                counts[w as usize] += 1;
            }
        }
        let n = images.len() as f64;
        for (w, &c) in counts.iter().enumerate() {
            let node = self.words[w] as usize;
            self.nodes[node].weight = if c > 0 { (n / c as f64).ln() } else { 0.0 };
        }
    }

    pub fn branching(&self) -> usize {
        self.k
    }

    pub fn levels(&self) -> usize {
        self.levels
    }

    pub fn n_words(&self) -> usize {
        self.words.len()
    }

    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// idf weight of a word.
    pub fn weight(&self, word: u32) -> f64 {
        self.nodes[self.words[word as usize] as usize].weight
    }

    /// Word of one descriptor by greedy descent.
    pub fn word_of(&self, d: &Descriptor) -> u32 {
        let mut node = &self.nodes[0];
        while node.n_children > 0 {
            let first = node.first_child as usize;
            let mut best = (first, u32::MAX);
            for c in first..first + node.n_children as usize {
                let h = hamming(&self.nodes[c].descriptor, d);
                if h < best.1 {
                    best = (c, h);
                }
            }
            node = &self.nodes[best.0];
        }
        node.word
    }

    /// L1-normalised tf-idf vector of an image's descriptors.
    pub fn transform(&self, descs: &[Descriptor]) -> BowVector {
        let pairs = descs
            .iter()
            .map(|d| {
                let w = self.word_of(d);
                (w, self.weight(w))
            })
            .filter(|p| p.1 > 0.0)
            .collect();
        let mut v = BowVector::from_pairs(pairs);
        v.normalize_l1();
        v
    }

    /// A short id for descriptor settings, e.g. `bovw-orb-k10L5-w9731-3f2a…`: branching, depth,
    /// word count and a 64-bit FNV-1a fingerprint of the serialised tree.
    pub fn model_id(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in self.to_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        format!(
            "bovw-orb-k{}L{}-w{}-{h:016x}",
            self.k,
            self.levels,
            self.words.len()
        )
    }

    /// Little-endian binary: `LOOPDBOW`, version u32, k u32, levels u32, node count u32, then
    /// per node: descriptor [u8; 32], first_child u32, n_children u32, word u32, weight f64.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(24 + self.nodes.len() * NODE_BYTES);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(self.k as u32).to_le_bytes());
        b.extend_from_slice(&(self.levels as u32).to_le_bytes());
        b.extend_from_slice(&(self.nodes.len() as u32).to_le_bytes());
        for n in &self.nodes {
            b.extend_from_slice(&n.descriptor);
            b.extend_from_slice(&n.first_child.to_le_bytes());
            b.extend_from_slice(&n.n_children.to_le_bytes());
            b.extend_from_slice(&n.word.to_le_bytes());
            b.extend_from_slice(&n.weight.to_le_bytes());
        }
        b
    }

    /// Reads [`Self::to_bytes`] output, checking the header and the tree structure.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, BovwError> {
        let bad = |m: String| BovwError::Format(m);
        if bytes.len() < 24 || &bytes[..8] != MAGIC {
            return Err(bad("not a loopd BoVW vocabulary (bad magic)".into()));
        }
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap_or([0; 4]));
        let version = u32_at(8);
        if version != VERSION {
            return Err(bad(format!(
                "unsupported vocabulary version {version} (expected {VERSION})"
            )));
        }
        let (k, levels, n) = (
            u32_at(12) as usize,
            u32_at(16) as usize,
            u32_at(20) as usize,
        );
        if bytes.len() != 24 + n * NODE_BYTES {
            return Err(bad(format!(
                "length {} does not match {n} nodes (expected {})",
                bytes.len(),
                24 + n * NODE_BYTES
            )));
        }
        let mut nodes = Vec::with_capacity(n);
        for i in 0..n {
            let o = 24 + i * NODE_BYTES;
            let mut descriptor = [0u8; 32];
            descriptor.copy_from_slice(&bytes[o..o + 32]);
            nodes.push(Node {
                descriptor,
                first_child: u32_at(o + 32),
                n_children: u32_at(o + 36),
                word: u32_at(o + 40),
                weight: f64::from_le_bytes(bytes[o + 44..o + 52].try_into().unwrap_or([0; 8])),
            });
        }
        let mut words = Vec::new();
        for (i, node) in nodes.iter().enumerate() {
            let end = node.first_child as usize + node.n_children as usize;
            if node.n_children > 0 && (node.first_child as usize <= i || end > n) {
                return Err(bad(format!("node {i}: children out of range")));
            }
            if node.n_children == 0 {
                if node.word as usize != words.len() {
                    return Err(bad(format!("node {i}: word id {} out of order", node.word)));
                }
                words.push(i as u32);
            }
        }
        if n == 0 {
            return Err(bad("empty tree".into()));
        }
        Ok(Self {
            k,
            levels,
            nodes,
            words,
        })
    }

    pub fn save(&self, path: &Path) -> Result<(), BovwError> {
        let io = |source| BovwError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut f = std::fs::File::create(path).map_err(io)?;
        f.write_all(&self.to_bytes()).map_err(io)?;
        Ok(())
    }

    pub fn load(path: &Path) -> Result<Self, BovwError> {
        let bytes = std::fs::read(path).map_err(|source| BovwError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}

/// Splits `node` (holding `members`, at depth `level`) and recurses into its children.
fn grow(
    descs: &[Descriptor],
    nodes: &mut Vec<Node>,
    node: usize,
    members: &[usize],
    level: usize,
    params: &VocabularyParams,
    rng: &mut ChaCha8Rng,
) {
    if level >= params.levels || members.len() <= 1 {
        return;
    }
    let clusters = kmajority::cluster(descs, members, params.k, params.max_iters, rng);
    let first = nodes.len();
    nodes[node].first_child = first as u32;
    nodes[node].n_children = clusters.len() as u32;
    for (centre, _) in &clusters {
        nodes.push(Node {
            descriptor: *centre,
            first_child: 0,
            n_children: 0,
            word: u32::MAX,
            weight: 0.0,
        });
    }
    for (i, (_, group)) in clusters.iter().enumerate() {
        grow(descs, nodes, first + i, group, level + 1, params, rng);
    }
}
