//! Face adjacency in compressed rows, for the engine.

use super::engine::FaceGraph;

/// Faces sharing an edge, in compressed sparse rows; neighbours ascending.
pub(crate) struct EdgeGraph {
    start: Vec<u32>,
    adj: Vec<u32>,
}

impl EdgeGraph {
    /// Builds the graph of triangles sharing an (undirected) edge. Every face on a
    /// non-manifold edge neighbours every other face on it.
    pub(crate) fn new(triangles: &[[u32; 3]]) -> EdgeGraph {
        let mut edges: Vec<(u32, u32, u32)> = Vec::with_capacity(triangles.len() * 3);
        for (f, t) in triangles.iter().enumerate() {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                edges.push((a.min(b), a.max(b), f as u32));
            }
        }
        edges.sort_unstable();
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        let mut i = 0;
        while i < edges.len() {
            let mut j = i + 1;
            while j < edges.len() && edges[j].0 == edges[i].0 && edges[j].1 == edges[i].1 {
                j += 1;
            }
            for x in i..j {
                for y in i..j {
                    if edges[x].2 != edges[y].2 {
                        pairs.push((edges[x].2, edges[y].2));
                    }
                }
            }
            i = j;
        }
        pairs.sort_unstable();
        pairs.dedup();
        let n = triangles.len();
        let mut start = vec![0u32; n + 1];
        for &(a, _) in &pairs {
            start[a as usize + 1] += 1;
        }
        for k in 0..n {
            start[k + 1] += start[k];
        }
        let adj = pairs.into_iter().map(|(_, b)| b).collect();
        EdgeGraph { start, adj }
    }

    /// Connected components, each ascending, ordered by their smallest face.
    pub(crate) fn components(&self) -> Vec<Vec<u32>> {
        let n = self.face_count();
        let mut seen = vec![false; n];
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for s in 0..n {
            if seen[s] {
                continue;
            }
            seen[s] = true;
            stack.push(s as u32);
            let mut comp = Vec::new();
            while let Some(f) = stack.pop() {
                comp.push(f);
                for &g in self.neighbors(f) {
                    if !seen[g as usize] {
                        seen[g as usize] = true;
                        stack.push(g);
                    }
                }
            }
            comp.sort_unstable();
            out.push(comp);
        }
        out
    }
}

impl FaceGraph for EdgeGraph {
    fn face_count(&self) -> usize {
        self.start.len() - 1
    }

    fn neighbors(&self, face: u32) -> &[u32] {
        let f = face as usize;
        &self.adj[self.start[f] as usize..self.start[f + 1] as usize]
    }
}
