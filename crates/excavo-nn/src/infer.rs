//! The planner's inference path for [`Seq2SeqDynamics`]: no tape, BatchNorm folded into the
//! preceding Linear, the ten action inputs precomputed, and a whole tree of action prefixes
//! evaluated level by level.
//!
//! In the decoder, step j's attention query is the state before the step, so the attention
//! context, `W_ih[ctx] ctx` and `W_hh s + b_hh` of a node are shared by all its children; a child
//! only adds its action's precomputed input gates and applies the GRU's element-wise update.
//! Brute force over `n^k` sequences then costs matrix products for the `1 + n + ... + n^(k-1)`
//! parents and element-wise work for the `n + ... + n^k` nodes, instead of `k n^k` full steps.
//! A model with a residual pose adds each node's predicted pose change to its parent's pose
//! (the root's being the last history pose).

use crate::fastmath;
use crate::layers::{Activation, Linear};
use crate::models::{Frames, N_ACTIONS, POSE_DIM, STATE_DIM, Seq2SeqDynamics};
use crate::ops::{add_row_bias, gemm};
use crate::{Error, Result, Tensor};

/// A folded dense layer: `act(x W^T + b)` (BatchNorm already folded into the Linear).
#[derive(Clone, Debug)]
struct FoldedLayer {
    linear: Linear,
    activation: Activation,
}

impl FoldedLayer {
    fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        out.resize(rows * self.linear.d_out(), 0.0);
        self.linear.forward_into(x, rows, out);
        self.activation.forward(out);
    }
}

/// A folded head: hidden layers then a linear output.
#[derive(Clone, Debug)]
struct FoldedMlp {
    layers: Vec<FoldedLayer>,
}

impl FoldedMlp {
    fn from_mlp(mlp: &crate::layers::Mlp) -> Self {
        let mut layers: Vec<FoldedLayer> = mlp
            .layers
            .iter()
            .map(|d| {
                let (linear, activation) = d.folded();
                FoldedLayer { linear, activation }
            })
            .collect();
        layers.push(FoldedLayer { linear: mlp.out.clone(), activation: Activation::Identity });
        Self { layers }
    }

    /// Forward into `out`, ping-ponging through `tmp` (no allocation once the buffers are big).
    fn forward_into(&self, x: &[f32], rows: usize, tmp: &mut Vec<f32>, out: &mut Vec<f32>) {
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            // The last layer writes `out`; earlier ones alternate so the input is never the output.
            let last = i + 1 == n;
            let write_out = (n - 1 - i).is_multiple_of(2);
            match (i == 0, write_out) {
                (true, true) => layer.forward(x, rows, out),
                (true, false) => layer.forward(x, rows, tmp),
                (false, true) => layer.forward(tmp, rows, out),
                (false, false) => layer.forward(out, rows, tmp),
            }
            debug_assert!(!last || write_out);
        }
    }
}

/// Reused buffers of the tree evaluation (large: they hold a whole level).
#[derive(Clone, Debug, Default)]
struct Scratch {
    states: Vec<f32>,
    children: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
    q: Vec<f32>,
    context: Vec<f32>,
    tmp: Vec<f32>,
    pose: Vec<f32>,
    force: Vec<f32>,
    /// The parents' predicted poses `[P, 4]` (residual pose only).
    parent_poses: Vec<f32>,
    /// The children's, which become the next level's parents.
    child_poses: Vec<f32>,
}

/// One decision's history, encoded: what every tree node attends to.
#[derive(Clone, Debug)]
pub struct HistoryContext {
    /// Encoder states `[l, H]`.
    enc: Vec<f32>,
    /// Attention keys `W1 h_i`, `[l, A]`.
    keys: Vec<f32>,
    /// The encoder's last state `[H]`, the decoder's start.
    last: Vec<f32>,
    /// The last history pose `[4]` (normalised), which a residual pose starts from.
    pose: Vec<f32>,
}

/// Predictions of a tree: `levels[d]` holds `[n^(d+1), 7]`, node `i` of level `d` being the
/// action sequence whose digits in base `n` (most significant first) are `i`.
#[derive(Clone, Debug, PartialEq)]
pub struct TreePredictions {
    /// Number of actions per node.
    pub branching: usize,
    /// Predicted states per level.
    pub levels: Vec<Tensor>,
}

impl TreePredictions {
    /// The predicted state after step `step` of leaf sequence `leaf` (at the deepest level).
    pub fn state(&self, leaf: usize, step: usize) -> &[f32] {
        let depth = self.levels.len();
        let node = leaf / self.branching.pow((depth - 1 - step) as u32);
        self.levels[step].row(node)
    }
}

/// A [`Seq2SeqDynamics`] prepared for planning (eval mode, folded). Rebuild after training.
#[derive(Clone, Debug)]
pub struct Seq2SeqInference {
    hidden: usize,
    attn: usize,
    /// `W_ih` columns acting on the context, `[3H, H]`.
    w_ih_ctx: Vec<f32>,
    /// Input gates of each action: `W_ih[a] emb(a) + b_ih`, `[10, 3H]`.
    action_gates: Vec<f32>,
    w_hh: Vec<f32>,
    b_hh: Vec<f32>,
    w_query: Vec<f32>,
    b_query: Vec<f32>,
    v: Vec<f32>,
    pose_head: FoldedMlp,
    force_head: FoldedMlp,
    residual_pose: bool,
    /// Each action's prior pose change (zeros without one).
    pose_prior: Vec<[f32; POSE_DIM]>,
    scratch: Scratch,
}

impl Seq2SeqInference {
    /// Prepares `model` (its current weights and running statistics).
    pub fn new(model: &Seq2SeqDynamics) -> Result<Self> {
        let h = model.hidden();
        let dec = &model.decoder;
        let a_dim = model.action.d_out();
        let w_ih = dec.weight_ih.value.data();
        let in_dim = dec.input();
        let mut w_ih_ctx = vec![0.0; 3 * h * h];
        for row in 0..3 * h {
            w_ih_ctx[row * h..(row + 1) * h]
                .copy_from_slice(&w_ih[row * in_dim + a_dim..row * in_dim + a_dim + h]);
        }
        // Action embeddings for the ten one-hot inputs, then their input gates.
        let mut eye = Tensor::zeros(&[N_ACTIONS, N_ACTIONS]);
        for a in 0..N_ACTIONS {
            eye.data_mut()[a * N_ACTIONS + a] = 1.0;
        }
        let emb = model.action.forward(&eye)?;
        let mut action_gates = vec![0.0; N_ACTIONS * 3 * h];
        for a in 0..N_ACTIONS {
            let e = emb.row(a);
            for row in 0..3 * h {
                let w = &w_ih[row * in_dim..row * in_dim + a_dim];
                action_gates[a * 3 * h + row] = dec.bias_ih.value.data()[row]
                    + w.iter().zip(e).map(|(w, e)| w * e).sum::<f32>();
            }
        }
        let att = &model.attention;
        Ok(Self {
            hidden: h,
            attn: att.w_query.d_out(),
            w_ih_ctx,
            action_gates,
            w_hh: dec.weight_hh.value.data().to_vec(),
            b_hh: dec.bias_hh.value.data().to_vec(),
            w_query: att.w_query.weight.value.data().to_vec(),
            b_query: att
                .w_query
                .bias
                .as_ref()
                .map(|b| b.value.data().to_vec())
                .unwrap_or_else(|| vec![0.0; att.w_query.d_out()]),
            v: att.v.weight.value.data().to_vec(),
            pose_head: FoldedMlp::from_mlp(&model.pose_head),
            force_head: FoldedMlp::from_mlp(&model.force_head),
            residual_pose: model.residual_pose(),
            pose_prior: model
                .pose_prior()
                .map_or_else(|| vec![[0.0; POSE_DIM]; N_ACTIONS], <[_]>::to_vec),
            scratch: Scratch::default(),
        })
    }

    /// Encodes one history of `l` frames (eval mode).
    pub fn context(&self, model: &Seq2SeqDynamics, frames: &Frames) -> Result<HistoryContext> {
        if frames.poses.rows() != model.history() {
            return Err(Error::Shape {
                context: "history frames".into(),
                expected: vec![model.history()],
                got: vec![frames.poses.rows()],
            });
        }
        let z = model.frame.forward(frames)?;
        let (enc, last) = model.encode(&z, 1)?;
        let keys = model.attention.keys(&enc).into_vec();
        let pose = frames.poses.row(model.history() - 1).to_vec();
        Ok(HistoryContext { enc: enc.into_vec(), keys, last: last.into_vec(), pose })
    }

    /// Shared per-parent work: the attention context and both gate products, into
    /// `scratch.gi` (`W_ih[ctx] ctx`) and `scratch.gh` (`W_hh s + b_hh`), from `scratch.states`.
    fn parent_gates(&self, ctx: &HistoryContext, parents: usize, scratch: &mut Scratch) {
        let (h, a) = (self.hidden, self.attn);
        let len = ctx.enc.len() / h;
        let states = &scratch.states[..parents * h];
        resize(&mut scratch.q, parents * a);
        gemm(&mut scratch.q, states, &self.w_query, parents, h, a, false, true, false);
        add_row_bias(&mut scratch.q, &self.b_query);
        resize(&mut scratch.context, parents * h);
        scratch.context.iter_mut().for_each(|c| *c = 0.0);
        let mut e = vec![0.0; a];
        let mut scores = vec![0.0; len];
        for p in 0..parents {
            let qp = &scratch.q[p * a..(p + 1) * a];
            for (i, score) in scores.iter_mut().enumerate() {
                let k = &ctx.keys[i * a..(i + 1) * a];
                for ((e, k), q) in e.iter_mut().zip(k).zip(qp) {
                    *e = fastmath::tanh(k + q);
                }
                *score = e.iter().zip(&self.v).map(|(e, v)| e * v).sum();
            }
            let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0;
            scores.iter_mut().for_each(|s| {
                *s = fastmath::exp(*s - max);
                sum += *s;
            });
            let c = &mut scratch.context[p * h..(p + 1) * h];
            for (i, score) in scores.iter().enumerate() {
                let w = score / sum;
                c.iter_mut().zip(&ctx.enc[i * h..(i + 1) * h]).for_each(|(c, e)| *c += w * e);
            }
        }
        resize(&mut scratch.gi, parents * 3 * h);
        gemm(
            &mut scratch.gi,
            &scratch.context,
            &self.w_ih_ctx,
            parents,
            h,
            3 * h,
            false,
            true,
            false,
        );
        resize(&mut scratch.gh, parents * 3 * h);
        gemm(&mut scratch.gh, states, &self.w_hh, parents, h, 3 * h, false, true, false);
        add_row_bias(&mut scratch.gh, &self.b_hh);
    }

    /// Both heads on `rows` states, as `[rows, 7]` (pose then force).
    fn heads(&self, states: &[f32], rows: usize, scratch: &mut Scratch) -> Tensor {
        self.pose_head.forward_into(states, rows, &mut scratch.tmp, &mut scratch.pose);
        self.force_head.forward_into(states, rows, &mut scratch.tmp, &mut scratch.force);
        let (pose, force) = (&scratch.pose, &scratch.force);
        let (pd, fd) = (pose.len() / rows.max(1), force.len() / rows.max(1));
        let mut out = Vec::with_capacity(rows * STATE_DIM);
        for r in 0..rows {
            out.extend_from_slice(&pose[r * pd..(r + 1) * pd]);
            out.extend_from_slice(&force[r * fd..(r + 1) * fd]);
        }
        Tensor::from_vec(&[rows, STATE_DIM], out).unwrap_or_default()
    }

    /// One decoder step: from `parents` states in `scratch.states` to one child per
    /// `(parent, action)` pair (which become `scratch.states`), returning their predictions.
    fn step(
        &self,
        ctx: &HistoryContext,
        parents: usize,
        pairs: &[(usize, usize)],
        scratch: &mut Scratch,
    ) -> Tensor {
        let h = self.hidden;
        self.parent_gates(ctx, parents, scratch);
        resize(&mut scratch.children, pairs.len() * h);
        let inp = ChildInputs {
            h,
            gi: &scratch.gi,
            gh: &scratch.gh,
            action_gates: &self.action_gates,
            states: &scratch.states,
        };
        update_children(inp, pairs, &mut scratch.children);
        std::mem::swap(&mut scratch.states, &mut scratch.children);
        let states = std::mem::take(&mut scratch.states);
        let mut pred = self.heads(&states, pairs.len(), scratch);
        scratch.states = states;
        if self.residual_pose {
            scratch.child_poses.clear();
            let parents = &scratch.parent_poses;
            for (row, &(p, a)) in pairs.iter().enumerate() {
                let out = &mut pred.data_mut()[row * STATE_DIM..row * STATE_DIM + POSE_DIM];
                let parent = &parents[p * POSE_DIM..(p + 1) * POSE_DIM];
                for ((o, p), d) in out.iter_mut().zip(parent).zip(self.pose_prior[a]) {
                    *o += p + d;
                }
                scratch.child_poses.extend_from_slice(out);
            }
            std::mem::swap(&mut scratch.parent_poses, &mut scratch.child_poses);
        }
        pred
    }

    /// Puts the decoder at the tree's root: the encoder's last state, the last history pose.
    fn start(ctx: &HistoryContext, scratch: &mut Scratch) {
        scratch.states.clear();
        scratch.states.extend_from_slice(&ctx.last);
        scratch.parent_poses.clear();
        scratch.parent_poses.extend_from_slice(&ctx.pose);
    }

    /// Predictions for every sequence of `depth` actions drawn from `actions` (each in `0..10`),
    /// evaluated through the prefix tree.
    pub fn evaluate_tree(
        &mut self,
        ctx: &HistoryContext,
        actions: &[usize],
        depth: usize,
    ) -> Result<TreePredictions> {
        check_actions(actions)?;
        let n = actions.len();
        let mut scratch = std::mem::take(&mut self.scratch);
        Self::start(ctx, &mut scratch);
        let mut parents = 1usize;
        let mut levels = Vec::with_capacity(depth);
        for _ in 0..depth {
            // Child c of parent p: row p * n + c, parent-major (lexicographic sequences).
            let pairs: Vec<(usize, usize)> =
                (0..parents).flat_map(|p| actions.iter().map(move |&a| (p, a))).collect();
            levels.push(self.step(ctx, parents, &pairs, &mut scratch));
            parents *= n;
        }
        self.scratch = scratch;
        Ok(TreePredictions { branching: n, levels })
    }

    /// Predictions `[N * k, 7]` (rows `s * k + j`) for `N` explicit sequences of length `k`,
    /// given flat as `sequences[s * k + j]` (random shooting, MCTS rollouts). Sequences that share
    /// a prefix share its evaluation: each level steps only the distinct prefixes (20,000 random
    /// sequences of length 7 have about 65,000 distinct prefixes, not 140,000).
    pub fn evaluate_sequences(
        &mut self,
        ctx: &HistoryContext,
        sequences: &[usize],
        k: usize,
    ) -> Result<Tensor> {
        check_actions(sequences)?;
        if k == 0 || !sequences.len().is_multiple_of(k) {
            return Err(Error::Shape {
                context: "sequences (N * k)".into(),
                expected: vec![k],
                got: vec![sequences.len()],
            });
        }
        let n = sequences.len() / k;
        let mut scratch = std::mem::take(&mut self.scratch);
        Self::start(ctx, &mut scratch);
        let mut out = Tensor::zeros(&[n * k, STATE_DIM]);
        // The prefix-trie node of every sequence at the previous level (the root first).
        let mut node = vec![0usize; n];
        let mut parents = 1usize;
        for j in 0..k {
            let mut slot = vec![usize::MAX; parents * N_ACTIONS];
            let mut pairs: Vec<(usize, usize)> = Vec::new();
            for (s, node) in node.iter_mut().enumerate() {
                let a = sequences[s * k + j];
                let key = *node * N_ACTIONS + a;
                if slot[key] == usize::MAX {
                    slot[key] = pairs.len();
                    pairs.push((*node, a));
                }
                *node = slot[key];
            }
            let pred = self.step(ctx, parents, &pairs, &mut scratch);
            for (s, &child) in node.iter().enumerate() {
                out.data_mut()[(s * k + j) * STATE_DIM..(s * k + j + 1) * STATE_DIM]
                    .copy_from_slice(pred.row(child));
            }
            parents = pairs.len();
        }
        self.scratch = scratch;
        Ok(out)
    }
}

fn resize(v: &mut Vec<f32>, n: usize) {
    v.resize(n, 0.0);
}

/// What every child update reads: the parents' shared gates (`gi`, `gh`, `[P, 3H]`), the action
/// gates (`[10, 3H]`) and the parents' states (`[P, H]`).
#[derive(Clone, Copy)]
struct ChildInputs<'a> {
    h: usize,
    gi: &'a [f32],
    gh: &'a [f32],
    action_gates: &'a [f32],
    states: &'a [f32],
}

/// The GRU update of every child `(parent, action)` in `pairs`, into `out` rows in order, split
/// over [`crate::num_threads`] threads when there are enough children.
fn update_children(inp: ChildInputs<'_>, pairs: &[(usize, usize)], out: &mut [f32]) {
    let threads = crate::num_threads();
    if threads <= 1 || pairs.len() < 1024 {
        return update_children_serial(inp, pairs, out);
    }
    use rayon::prelude::*;
    let chunk = pairs.len().div_ceil(threads);
    out.par_chunks_mut(chunk * inp.h).zip(pairs.par_chunks(chunk)).for_each(|(out, pairs)| {
        update_children_serial(inp, pairs, out);
    });
}

/// Dispatches at run time to an AVX2+FMA build of the same loop where the CPU has it (8 lanes
/// instead of the baseline target's 4); results are the same up to FMA rounding.
fn update_children_serial(inp: ChildInputs<'_>, pairs: &[(usize, usize)], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), which is all the
            // `target_feature` function requires; it is otherwise safe code.
            #[allow(unsafe_code)]
            unsafe {
                update_children_avx2(inp, pairs, out)
            };
            return;
        }
    }
    update_children_generic(inp, pairs, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn update_children_avx2(inp: ChildInputs<'_>, pairs: &[(usize, usize)], out: &mut [f32]) {
    update_children_generic(inp, pairs, out);
}

/// The loop body shared by both builds (inlined into each).
#[inline(always)]
fn update_children_generic(inp: ChildInputs<'_>, pairs: &[(usize, usize)], out: &mut [f32]) {
    let ChildInputs { h, gi, gh, action_gates, states } = inp;
    for (row, &(p, a)) in pairs.iter().enumerate() {
        let gi = &gi[p * 3 * h..(p + 1) * 3 * h];
        let gh = &gh[p * 3 * h..(p + 1) * 3 * h];
        let act = &action_gates[a * 3 * h..(a + 1) * 3 * h];
        let parent = &states[p * h..(p + 1) * h];
        let out = &mut out[row * h..(row + 1) * h];
        let (gi_r, gi_z, gi_n) = (&gi[..h], &gi[h..2 * h], &gi[2 * h..3 * h]);
        let (gh_r, gh_z, gh_n) = (&gh[..h], &gh[h..2 * h], &gh[2 * h..3 * h]);
        let (a_r, a_z, a_n) = (&act[..h], &act[h..2 * h], &act[2 * h..3 * h]);
        for j in 0..h {
            let r = fastmath::sigmoid(gi_r[j] + a_r[j] + gh_r[j]);
            let z = fastmath::sigmoid(gi_z[j] + a_z[j] + gh_z[j]);
            let n = fastmath::tanh(gi_n[j] + a_n[j] + r * gh_n[j]);
            out[j] = (1.0 - z) * n + z * parent[j];
        }
    }
}

fn check_actions(actions: &[usize]) -> Result<()> {
    match actions.iter().find(|&&a| a >= N_ACTIONS) {
        Some(&a) => Err(Error::Shape {
            context: "action out of range".into(),
            expected: vec![N_ACTIONS],
            got: vec![a],
        }),
        None => Ok(()),
    }
}
