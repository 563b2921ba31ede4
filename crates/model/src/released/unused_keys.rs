//! The keys the released checkpoints store but no inference forward reads, with their shapes
//! (`K` = the classes): ResNet-50's `layer4` (mmdet evaluates it, `out_indices = (2,)` discards
//! it), the training-only heads (`occ_header`, `sem_header`, `tail_mlp`), the depth branch's
//! unused 1:1 deconvolutions, the SGFE blocks' `scale_selection` and the prototype modules'
//! `prototype_proj`. `proood model import` checks them like every other key (present, of this
//! shape and dtype) and leaves them out of the converted checkpoint. Every `running_mean` of a
//! batch norm also comes with an int64 `num_batches_tracked` scalar, checked and left out too.

/// One dimension of a stored shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    N(i64),
    /// The number of classes K.
    K,
}

use Dim::{K, N};

/// (key, shape) of every stored-but-unused float32 tensor.
pub const UNUSED: &[(&str, &[Dim])] = &[
    (
        "img_backbone.layer4.0.conv1.weight",
        &[N(512), N(1024), N(1), N(1)],
    ),
    ("img_backbone.layer4.0.bn1.weight", &[N(512)]),
    ("img_backbone.layer4.0.bn1.bias", &[N(512)]),
    ("img_backbone.layer4.0.bn1.running_mean", &[N(512)]),
    ("img_backbone.layer4.0.bn1.running_var", &[N(512)]),
    (
        "img_backbone.layer4.0.conv2.weight",
        &[N(512), N(512), N(3), N(3)],
    ),
    ("img_backbone.layer4.0.bn2.weight", &[N(512)]),
    ("img_backbone.layer4.0.bn2.bias", &[N(512)]),
    ("img_backbone.layer4.0.bn2.running_mean", &[N(512)]),
    ("img_backbone.layer4.0.bn2.running_var", &[N(512)]),
    (
        "img_backbone.layer4.0.conv3.weight",
        &[N(2048), N(512), N(1), N(1)],
    ),
    ("img_backbone.layer4.0.bn3.weight", &[N(2048)]),
    ("img_backbone.layer4.0.bn3.bias", &[N(2048)]),
    ("img_backbone.layer4.0.bn3.running_mean", &[N(2048)]),
    ("img_backbone.layer4.0.bn3.running_var", &[N(2048)]),
    (
        "img_backbone.layer4.0.downsample.0.weight",
        &[N(2048), N(1024), N(1), N(1)],
    ),
    ("img_backbone.layer4.0.downsample.1.weight", &[N(2048)]),
    ("img_backbone.layer4.0.downsample.1.bias", &[N(2048)]),
    (
        "img_backbone.layer4.0.downsample.1.running_mean",
        &[N(2048)],
    ),
    ("img_backbone.layer4.0.downsample.1.running_var", &[N(2048)]),
    (
        "img_backbone.layer4.1.conv1.weight",
        &[N(512), N(2048), N(1), N(1)],
    ),
    ("img_backbone.layer4.1.bn1.weight", &[N(512)]),
    ("img_backbone.layer4.1.bn1.bias", &[N(512)]),
    ("img_backbone.layer4.1.bn1.running_mean", &[N(512)]),
    ("img_backbone.layer4.1.bn1.running_var", &[N(512)]),
    (
        "img_backbone.layer4.1.conv2.weight",
        &[N(512), N(512), N(3), N(3)],
    ),
    ("img_backbone.layer4.1.bn2.weight", &[N(512)]),
    ("img_backbone.layer4.1.bn2.bias", &[N(512)]),
    ("img_backbone.layer4.1.bn2.running_mean", &[N(512)]),
    ("img_backbone.layer4.1.bn2.running_var", &[N(512)]),
    (
        "img_backbone.layer4.1.conv3.weight",
        &[N(2048), N(512), N(1), N(1)],
    ),
    ("img_backbone.layer4.1.bn3.weight", &[N(2048)]),
    ("img_backbone.layer4.1.bn3.bias", &[N(2048)]),
    ("img_backbone.layer4.1.bn3.running_mean", &[N(2048)]),
    ("img_backbone.layer4.1.bn3.running_var", &[N(2048)]),
    (
        "img_backbone.layer4.2.conv1.weight",
        &[N(512), N(2048), N(1), N(1)],
    ),
    ("img_backbone.layer4.2.bn1.weight", &[N(512)]),
    ("img_backbone.layer4.2.bn1.bias", &[N(512)]),
    ("img_backbone.layer4.2.bn1.running_mean", &[N(512)]),
    ("img_backbone.layer4.2.bn1.running_var", &[N(512)]),
    (
        "img_backbone.layer4.2.conv2.weight",
        &[N(512), N(512), N(3), N(3)],
    ),
    ("img_backbone.layer4.2.bn2.weight", &[N(512)]),
    ("img_backbone.layer4.2.bn2.bias", &[N(512)]),
    ("img_backbone.layer4.2.bn2.running_mean", &[N(512)]),
    ("img_backbone.layer4.2.bn2.running_var", &[N(512)]),
    (
        "img_backbone.layer4.2.conv3.weight",
        &[N(2048), N(512), N(1), N(1)],
    ),
    ("img_backbone.layer4.2.bn3.weight", &[N(2048)]),
    ("img_backbone.layer4.2.bn3.bias", &[N(2048)]),
    ("img_backbone.layer4.2.bn3.running_mean", &[N(2048)]),
    ("img_backbone.layer4.2.bn3.running_var", &[N(2048)]),
    (
        "pts_bbox_head.input_prototype_module.prototype_proj.0.weight",
        &[N(64), N(128)],
    ),
    (
        "pts_bbox_head.input_prototype_module.prototype_proj.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.output_prototype_module.prototype_proj.0.weight",
        &[N(64), N(64)],
    ),
    (
        "pts_bbox_head.output_prototype_module.prototype_proj.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.tail_voxel_selector.prototype_module.prototype_proj.0.weight",
        &[N(64), N(128)],
    ),
    (
        "pts_bbox_head.tail_voxel_selector.prototype_module.prototype_proj.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.tail_voxel_selector.tail_mlp.0.weight",
        &[N(64)],
    ),
    (
        "pts_bbox_head.tail_voxel_selector.tail_mlp.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.tail_voxel_selector.tail_mlp.1.weight",
        &[K, N(64)],
    ),
    ("pts_bbox_head.tail_voxel_selector.tail_mlp.1.bias", &[K]),
    (
        "pts_bbox_head.sgb.proj_block.scale_selection.0.weight",
        &[N(128), N(256)],
    ),
    (
        "pts_bbox_head.sgb.proj_block.scale_selection.0.bias",
        &[N(128)],
    ),
    (
        "pts_bbox_head.sgb.proj_block_down.scale_selection.0.weight",
        &[N(128), N(256)],
    ),
    (
        "pts_bbox_head.sgb.proj_block_down.scale_selection.0.bias",
        &[N(128)],
    ),
    (
        "pts_bbox_head.occ_header.0.conv_in.weight",
        &[N(64), N(128), N(3), N(3), N(3)],
    ),
    ("pts_bbox_head.occ_header.0.conv_in.bias", &[N(64)]),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_mx.weight",
        &[N(9), N(64), N(1), N(1), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.0.weight",
        &[N(64), N(64), N(1), N(1), N(3)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.1.weight",
        &[N(64), N(64), N(1), N(1), N(5)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.1.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.2.weight",
        &[N(64), N(64), N(1), N(1), N(7)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1x1xk.2.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.0.weight",
        &[N(64), N(64), N(1), N(3), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.1.weight",
        &[N(64), N(64), N(1), N(5), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.1.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.2.weight",
        &[N(64), N(64), N(1), N(7), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_1xkx1.2.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.0.weight",
        &[N(64), N(64), N(3), N(1), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.0.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.1.weight",
        &[N(64), N(64), N(5), N(1), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.1.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.2.weight",
        &[N(64), N(64), N(7), N(1), N(1)],
    ),
    (
        "pts_bbox_head.occ_header.0.diffusion.0.conv_kx1x1.2.bias",
        &[N(64)],
    ),
    (
        "pts_bbox_head.occ_header.0.aspp.reduce.weight",
        &[N(32), N(64), N(1), N(1), N(1)],
    ),
    ("pts_bbox_head.occ_header.0.aspp.reduce.bias", &[N(32)]),
    (
        "pts_bbox_head.occ_header.0.aspp.aspp_1.weight",
        &[N(32), N(32), N(3), N(3), N(3)],
    ),
    ("pts_bbox_head.occ_header.0.aspp.aspp_1.bias", &[N(32)]),
    (
        "pts_bbox_head.occ_header.0.aspp.aspp_2.weight",
        &[N(32), N(32), N(3), N(3), N(3)],
    ),
    ("pts_bbox_head.occ_header.0.aspp.aspp_2.bias", &[N(32)]),
    (
        "pts_bbox_head.occ_header.0.aspp.aspp_4.weight",
        &[N(32), N(32), N(3), N(3), N(3)],
    ),
    ("pts_bbox_head.occ_header.0.aspp.aspp_4.bias", &[N(32)]),
    (
        "pts_bbox_head.occ_header.0.aspp.fusion.weight",
        &[N(64), N(96), N(1), N(1), N(1)],
    ),
    ("pts_bbox_head.occ_header.0.aspp.fusion.bias", &[N(64)]),
    (
        "pts_bbox_head.occ_header.1.weight",
        &[N(1), N(64), N(3), N(3), N(3)],
    ),
    ("pts_bbox_head.occ_header.1.bias", &[N(1)]),
    ("pts_bbox_head.sem_header.mlp_head.0.weight", &[N(128)]),
    ("pts_bbox_head.sem_header.mlp_head.0.bias", &[N(128)]),
    ("pts_bbox_head.sem_header.mlp_head.1.weight", &[K, N(128)]),
    ("pts_bbox_head.sem_header.mlp_head.1.bias", &[K]),
    (
        "pts_bbox_head.pts_header.voxelize.soft_model.proj_block.scale_selection.0.weight",
        &[N(16), N(32)],
    ),
    (
        "pts_bbox_head.pts_header.voxelize.soft_model.proj_block.scale_selection.0.bias",
        &[N(16)],
    ),
    (
        "pts_bbox_head.pts_header.deconv_1_8__1_1.weight",
        &[N(4), N(4), N(8), N(8)],
    ),
    ("pts_bbox_head.pts_header.deconv_1_8__1_1.bias", &[N(4)]),
    (
        "pts_bbox_head.pts_header.deconv_1_4__1_1.weight",
        &[N(8), N(8), N(4), N(4)],
    ),
    ("pts_bbox_head.pts_header.deconv_1_4__1_1.bias", &[N(8)]),
];

/// The shape of `dims` for `k` classes.
pub fn shape(dims: &[Dim], k: i64) -> Vec<i64> {
    dims.iter()
        .map(|d| match d {
            N(n) => *n,
            K => k,
        })
        .collect()
}
