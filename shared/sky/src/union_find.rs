//! A union-find (disjoint sets) over `0..n`: the one the graph search, the inter-orbit report
//! and the shadows' clock groups share.

/// Disjoint sets over `0..n`. The root of a set is always its smallest element, so the sets and
/// their roots do not depend on the order of the joins.
#[derive(Debug, Clone)]
pub(crate) struct UnionFind {
    parent: Vec<usize>,
    components: usize,
}

impl UnionFind {
    /// `n` singleton sets.
    pub(crate) fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n).collect(),
            components: n,
        }
    }

    /// The root (smallest element) of the set of `x`, halving the path on the way.
    pub(crate) fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Joins the sets of `a` and `b`; returns the new root and the absorbed root, or `None` if
    /// they were already joined.
    pub(crate) fn union(&mut self, a: usize, b: usize) -> Option<(usize, usize)> {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return None;
        }
        let (root, gone) = (ra.min(rb), ra.max(rb));
        self.parent[gone] = root;
        self.components -= 1;
        Some((root, gone))
    }

    /// The number of disjoint sets.
    pub(crate) fn components(&self) -> usize {
        self.components
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sets of a chain and a separate pair, against the components one can count by hand.
    #[test]
    fn joins_count_components_and_keep_the_smallest_root() {
        let mut uf = UnionFind::new(7);
        assert_eq!(uf.union(5, 3), Some((3, 5)));
        assert_eq!(uf.union(3, 4), Some((3, 4)));
        assert_eq!(uf.union(6, 1), Some((1, 6)));
        assert_eq!(uf.union(4, 5), None);
        assert_eq!(uf.components(), 4); // {0}, {1, 6}, {2}, {3, 4, 5}
        assert_eq!(uf.union(6, 4), Some((1, 3)));
        let roots: Vec<usize> = (0..7).map(|x| uf.find(x)).collect();
        assert_eq!(roots, vec![0, 1, 2, 1, 1, 1, 1]);
        assert_eq!(uf.components(), 3);
    }
}
