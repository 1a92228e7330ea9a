//! k-majority clustering of binary descriptors (k-medians under the Hamming distance), seeded
//! with k-means++ (Arthur & Vassilvitskii 2007), as DBoW2's `HKmeansStep` for `FORB`.
//!
//! * Seeding: first centre uniform; each next centre is drawn with probability proportional to
//!   `D(x)²`, the squared Hamming distance to the nearest centre chosen so far.
//! * Iteration: assign every descriptor to its nearest centre (ties: lowest centre index), then
//!   set each centre to the bitwise majority of its members (bit set when at least ⌈n/2⌉ members
//!   have it, DBoW2 `FORB::meanValue`); stop when no assignment changes or after `max_iters`.
//! * Clusters left empty are dropped.

use rand::Rng;

use crate::orb::{Descriptor, hamming};

/// Bitwise majority of `members` (bit set when ≥ ⌈n/2⌉ of them have it).
pub fn majority(descs: &[Descriptor], members: &[usize]) -> Descriptor {
    let mut counts = [0u32; 256];
    for &m in members {
        let d = &descs[m];
        for (bit, c) in counts.iter_mut().enumerate() {
            *c += ((d[bit / 8] >> (bit % 8)) & 1) as u32;
        }
    }
    let n = members.len() as u32;
    let need = n / 2 + n % 2;
    let mut out = [0u8; 32];
    for (bit, &c) in counts.iter().enumerate() {
        if n > 0 && c >= need {
            out[bit / 8] |= 1 << (bit % 8);
        }
    }
    out
}

/// Index of the nearest centre (lowest index on ties) and its distance.
#[inline]
pub fn nearest(centres: &[Descriptor], d: &Descriptor) -> (usize, u32) {
    let mut best = (0usize, u32::MAX);
    for (i, c) in centres.iter().enumerate() {
        let h = hamming(c, d);
        if h < best.1 {
            best = (i, h);
        }
    }
    best
}

/// k-means++ seeds among `members` (indices into `descs`).
fn seed(descs: &[Descriptor], members: &[usize], k: usize, rng: &mut impl Rng) -> Vec<Descriptor> {
    let mut centres = Vec::with_capacity(k);
    centres.push(descs[members[rng.random_range(0..members.len())]]);
    let mut d2: Vec<f64> = members
        .iter()
        .map(|&m| (hamming(&descs[m], &centres[0]) as f64).powi(2))
        .collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        if total <= 0.0 {
            break; // fewer distinct descriptors than k
        }
        let mut cut = rng.random_range(0.0..total);
        let mut pick = members.len() - 1;
        for (i, &v) in d2.iter().enumerate() {
            if cut < v {
                pick = i;
                break;
            }
            cut -= v;
        }
        let c = descs[members[pick]];
        centres.push(c);
        for (v, &m) in d2.iter_mut().zip(members) {
            let h = (hamming(&descs[m], &c) as f64).powi(2);
            if h < *v {
                *v = h;
            }
        }
    }
    centres
}

/// Clusters `members` into at most `k` groups. Returns `(centre, member indices)` per non-empty
/// cluster. With `members.len() ≤ k` every descriptor is its own cluster (DBoW2).
pub fn cluster(
    descs: &[Descriptor],
    members: &[usize],
    k: usize,
    max_iters: usize,
    rng: &mut impl Rng,
) -> Vec<(Descriptor, Vec<usize>)> {
    if members.is_empty() {
        return Vec::new();
    }
    if members.len() <= k {
        return members.iter().map(|&m| (descs[m], vec![m])).collect();
    }
    let mut centres = seed(descs, members, k, rng);
    let mut assign = vec![usize::MAX; members.len()];
    for _ in 0..max_iters.max(1) {
        let mut changed = false;
        for (a, &m) in assign.iter_mut().zip(members) {
            let (c, _) = nearest(&centres, &descs[m]);
            if *a != c {
                *a = c;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        let mut groups = vec![Vec::new(); centres.len()];
        for (&a, &m) in assign.iter().zip(members) {
            groups[a].push(m);
        }
        for (c, g) in centres.iter_mut().zip(&groups) {
            if !g.is_empty() {
                *c = majority(descs, g);
            }
        }
    }
    let mut groups = vec![Vec::new(); centres.len()];
    for (&a, &m) in assign.iter().zip(members) {
        groups[a].push(m);
    }
    centres
        .into_iter()
        .zip(groups)
        .filter(|(_, g)| !g.is_empty())
        .collect()
}
