"""OpdRcnn model tests on tiny inputs: losses, frames, flips, weights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from fixtures_dataset import write_fixture_dataset

from opdsynth.dataset.reader import (
    extrinsic_matrix,
    extrinsic_vector12,
    intrinsic_matrix,
    project_points_cam,
)
from opdsynth.learn.data import OpdDataset, hflip_sample
from opdsynth.learn.model.frames import (
    affine_inverse,
    matrix_from_vector12,
    transform_motion,
    vector12_from_matrix,
)
from opdsynth.learn.model.losses import extrinsic_loss, motion_loss
from opdsynth.learn.model.opdrcnn import OpdRcnnConfig, build_opdrcnn, load_pretrained, pretrained_path

TINY = dict(backbone="resnet18", representation_size=128, box_batch_size_per_image=32)
MOTION_KEYS = {"loss_motion_type", "loss_motion_axis", "loss_motion_origin"}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return write_fixture_dataset(
        tmp_path_factory.mktemp("fixture"), size=64, views=2, models={"train": (101,), "test": (301,)}
    )


def _batch(data_dir, input: str):
    ds = OpdDataset(data_dir, "train", input)
    images, targets = zip(*(ds[i] for i in range(2)), strict=True)
    return list(images), list(targets)


def _empty_target(target):
    t = dict(target)
    for k in ("boxes", "labels", "masks", "motion_type", "motion_axis", "motion_origin", "motion_closed"):
        t[k] = t[k][:0]
    return t


def test_motion_loss_pinned_values():
    type_logits = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    axis_pred = torch.tensor([[0.0, 2.0, 0.0], [3.0, 0.0, 4.0]])  # unit: (0,1,0), (0.6,0,0.8)
    origin_pred = torch.tensor([[1.0, 2.0, 3.0], [50.0, 50.0, 50.0]])  # the translation's origin is ignored
    gt_type = torch.tensor([0, 1])
    gt_axis = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    gt_origin = torch.tensor([[1.0, 0.0, 3.5], [0.0, 0.0, 0.0]])
    losses = motion_loss(type_logits, axis_pred, origin_pred, gt_type, gt_axis, gt_origin, num_sampled=4)
    ce = math.log(1 + math.exp(-2)) + math.log(1 + math.exp(-1))
    assert losses["loss_motion_type"].item() == pytest.approx(1.0 * ce / 4)
    # smooth L1 (beta 1) of (-0.4, 0, 0.8): 0.08 + 0.32
    assert losses["loss_motion_axis"].item() == pytest.approx(8.0 * 0.4 / 4)
    # of (0, 2, -0.5): 1.5 + 0.125
    assert losses["loss_motion_origin"].item() == pytest.approx(8.0 * 1.625 / 4)
    ext = extrinsic_loss(torch.zeros(2, 12), torch.ones(2, 12), torch.tensor([True, False]))
    assert ext["loss_motion_extrinsic"].item() == pytest.approx(15.0 * 0.5)


def test_motion_loss_of_no_foreground_is_exactly_zero():
    z = torch.zeros(0, 3, requires_grad=True)
    losses = motion_loss(
        torch.zeros(0, 2),
        z,
        z,
        torch.zeros(0, dtype=torch.long),
        torch.zeros(0, 3),
        torch.zeros(0, 3),
        num_sampled=0,
    )
    assert all(v.item() == 0.0 for v in losses.values())


@pytest.mark.parametrize("model", ["opdrcnn-c", "opdrcnn-o"])
def test_image_without_parts_gives_exactly_zero_motion_loss(data_dir, model):
    torch.manual_seed(0)
    net = build_opdrcnn(OpdRcnnConfig(model=model, input="rgb", **TINY)).train()
    images, targets = _batch(data_dir, "rgb")
    losses = net(images, [_empty_target(t) for t in targets])
    assert MOTION_KEYS <= set(losses)
    for k in MOTION_KEYS:
        assert losses[k].item() == 0.0 and not math.copysign(1.0, losses[k].item()) < 0


@pytest.mark.parametrize("model", ["opdrcnn-c", "opdrcnn-o"])
@pytest.mark.parametrize("input", ["rgb", "depth", "rgbd"])
def test_forward_backward_and_inference(data_dir, model, input):
    torch.manual_seed(0)
    net = build_opdrcnn(OpdRcnnConfig(model=model, input=input, state_head=input == "rgbd", **TINY)).train()
    images, targets = _batch(data_dir, input)
    assert images[0].shape[0] == {"rgb": 3, "depth": 1, "rgbd": 4}[input]
    losses = net(images, targets)
    assert MOTION_KEYS <= set(losses)
    assert ("loss_motion_extrinsic" in losses) == (model == "opdrcnn-o")
    assert ("loss_motion_state" in losses) == (input == "rgbd")
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    assert net.roi_heads.motion_head.axis_layer[0].weight.grad.abs().sum() > 0
    assert net.backbone.body.conv1.weight.grad is not None
    net.eval()
    with torch.no_grad():
        out = net(images[:1])[0]
    n = len(out["boxes"])
    assert out["motion_axis"].shape == (n, 3) and out["motion_origin"].shape == (n, 3)
    assert out["motion_type"].shape == (n,) and out["masks"].shape[1:] == (1, 64, 64)
    if n:
        assert torch.allclose(out["motion_axis"].norm(dim=1), torch.ones(n), atol=1e-5)
    assert ("extrinsic" in out) == (model == "opdrcnn-o")


def test_opdrcnn_o_maps_world_predictions_back_to_the_camera(data_dir):
    net = build_opdrcnn(OpdRcnnConfig(model="opdrcnn-o", input="rgb", score_thresh=0.0, **TINY)).eval()
    info = OpdDataset(data_dir, "train", "rgb").image_info(0)
    t_world_cam = extrinsic_matrix(info)
    vec12 = torch.tensor(extrinsic_vector12(info["camera"]["extrinsic"]["matrix"]), dtype=torch.float32)
    axis_w, origin_w = torch.tensor([0.0, 0.0, 1.0]), torch.tensor([-0.25, 0.4, 0.5])

    class Fixed(torch.nn.Module):
        def __init__(self, fn):
            super().__init__()
            self.fn, self.state_layer = fn, None
            self.feature_key = "0"  # as an extrinsic head: the FPN level it reads (p2)

        def forward(self, x):
            return self.fn(x)

    net.roi_heads.extrinsic_head = Fixed(lambda p2: vec12.expand(p2.shape[0], 12))
    net.roi_heads.motion_head = Fixed(
        lambda f: {
            "type_logits": torch.zeros(len(f), 2),
            "axis": axis_w.expand(len(f), 3),
            "origin": origin_w.expand(len(f), 3),
        }
    )
    with torch.no_grad():
        out = net([torch.rand(3, 64, 64) * 255])[0]
    assert len(out["boxes"]) > 0
    cam_from_world = np.linalg.inv(t_world_cam)
    expected_axis = cam_from_world[:3, :3] @ axis_w.numpy()
    expected_origin = cam_from_world[:3, :3] @ origin_w.numpy() + cam_from_world[:3, 3]
    assert np.allclose(out["motion_axis"][0].numpy(), expected_axis, atol=1e-5)
    assert np.allclose(out["motion_origin"][0].numpy(), expected_origin, atol=1e-5)


def test_extrinsic_twelve_vector_and_frames(data_dir):
    info = OpdDataset(data_dir, "train", "rgb").image_info(0)
    t = torch.tensor(extrinsic_matrix(info))
    vec = torch.tensor(extrinsic_vector12(info["camera"]["extrinsic"]["matrix"]))
    assert torch.allclose(matrix_from_vector12(vec), t)
    assert torch.allclose(vector12_from_matrix(t), vec)
    assert torch.allclose(affine_inverse(t), torch.linalg.inv(t), atol=1e-9)
    axis, origin = torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[0.1, 0.2, -2.0]])
    back = transform_motion(*transform_motion(axis, origin, t), torch.linalg.inv(t))
    assert torch.allclose(back[0], axis) and torch.allclose(back[1], origin)


def test_world_targets_match_the_annotated_object_frame(data_dir):
    ds = OpdDataset(data_dir, "train", "rgb")
    _, target = ds[0]
    anns = ds.coco.imgToAnns[ds.image_info(0)["id"]]
    axis_w, origin_w = transform_motion(
        target["motion_axis"].double(),
        target["motion_origin"].double(),
        matrix_from_vector12(target["extrinsic"].double()),
    )
    assert np.allclose(axis_w.numpy(), [a["motion"]["axis_obj"] for a in anns], atol=1e-5)
    assert np.allclose(origin_w.numpy(), [a["motion"]["origin_obj"] for a in anns], atol=1e-5)


def test_flip_mirrors_the_motion_in_the_image(data_dir):
    ds = OpdDataset(data_dir, "train", "rgbd")
    image, target = ds[0]
    info = ds.image_info(0)
    k = intrinsic_matrix(info, 64, 64)
    flipped, ft = hflip_sample(image, target, mirror_motion=True)
    assert torch.equal(flipped[:, :, 0], image[:, :, -1])
    for key in ("motion_axis", "motion_origin"):
        assert torch.allclose(ft[key][:, 1:], target[key][:, 1:]) and torch.allclose(
            ft[key][:, 0], -target[key][:, 0]
        )
    for t in (target, ft):  # the axis tip lands where the mirrored image puts it
        t["tip"] = (t["motion_origin"] + 0.1 * t["motion_axis"]).numpy()
    for key in ("motion_origin", "tip"):
        before = project_points_cam(np.asarray(target[key]), k)
        after = project_points_cam(np.asarray(ft[key]), k)
        assert np.allclose(after[:, 0], 64 - before[:, 0]) and np.allclose(after[:, 1], before[:, 1])
    assert torch.equal(ft["masks"], target["masks"].flip(-1))
    cols = torch.nonzero(ft["masks"][0].any(0))[:, 0]
    assert ft["boxes"][0, 0] == cols.min() and ft["boxes"][0, 2] == cols.max() + 1
    _, invalid = hflip_sample(image, target, mirror_motion=False)
    assert not bool(invalid["motion_valid"]) and torch.equal(invalid["motion_axis"], target["motion_axis"])


def test_pretrained_backbone_loads_and_adapts_conv1(tmp_path):
    import torchvision

    source = torchvision.models.resnet18(weights=None).state_dict()
    torch.save(source, tmp_path / "r18.pth")
    net = build_opdrcnn(OpdRcnnConfig(model="opdrcnn-c", input="rgbd", **TINY))
    report = load_pretrained(net, tmp_path / "r18.pth")
    conv1 = net.backbone.body.conv1.weight.detach()
    assert torch.equal(conv1[:, :3], source["conv1.weight"])
    assert torch.allclose(conv1[:, 3:], source["conv1.weight"].mean(1, keepdim=True))
    assert torch.equal(net.backbone.body.layer4[1].conv2.weight.detach(), source["layer4.1.conv2.weight"])
    assert "backbone.body.conv1.weight" in report["loaded"]
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        pretrained_path(str(tmp_path / "missing.pth"), "resnet18")
    assert pretrained_path("none", "resnet50") is None


def test_training_reuses_the_box_head_features_of_the_sampled_proposals(data_dir):
    torch.manual_seed(0)
    net = build_opdrcnn(OpdRcnnConfig(model="opdrcnn-c", input="rgb", **TINY)).train()
    calls = []
    net.roi_heads.box_head.register_forward_hook(lambda m, i, o: calls.append(o.shape[0]))
    images, targets = _batch(data_dir, "rgb")
    losses = net(images, targets)
    assert len(calls) == 1 and losses["loss_motion_axis"].item() > 0


def test_flip_with_mirrored_extrinsic_keeps_a_rigid_camera_and_mirrors_world_motion(data_dir):
    from opdsynth.learn.data import OBJECT_MIRROR
    from opdsynth.learn.model.frames import matrix_from_vector12, transform_motion

    ds = OpdDataset(data_dir, "train", "rgbd")
    _, target = ds[0]
    _, ft = hflip_sample(torch.zeros(4, 64, 64), target, mirror_motion=True, mirror_extrinsic=True)
    assert bool(ft["motion_valid"])
    before, after = matrix_from_vector12(target["extrinsic"]), matrix_from_vector12(ft["extrinsic"])
    r = after[:3, :3].double()
    assert torch.allclose(r.T @ r, torch.eye(3, dtype=torch.float64), atol=1e-5)
    assert torch.det(r).item() == pytest.approx(1.0, abs=1e-5)  # a rotation: two reflections
    m_obj = torch.tensor(OBJECT_MIRROR)
    assert torch.allclose(after[:3, 3], before[:3, 3] * m_obj)  # the camera centre, mirrored left-right
    axis_w, origin_w = transform_motion(target["motion_axis"], target["motion_origin"], before)
    axis_f, origin_f = transform_motion(ft["motion_axis"], ft["motion_origin"], after)
    assert torch.allclose(axis_f, axis_w * m_obj, atol=1e-5) and torch.allclose(
        origin_f, origin_w * m_obj, atol=1e-5
    )


def test_read_checkpoint_checks_the_file_and_reads_only_what_is_touched_with_mmap(tmp_path):
    from opdsynth.learn.model.opdrcnn import read_checkpoint

    run = tmp_path / "run"
    run.mkdir()
    weights = torch.arange(6, dtype=torch.float32)
    torch.save({"model": {"w": weights}, "model_config": {"model": "opdrcnn-o"}, "step": 7}, run / "checkpoint.pt")
    for mmap in (False, True):
        ckpt = read_checkpoint(run, mmap=mmap)  # a run folder means its checkpoint.pt
        assert ckpt["step"] == 7 and ckpt["model_config"] == {"model": "opdrcnn-o"}
        assert torch.equal(ckpt["model"]["w"], weights)
    torch.save({"state_dict": {"w": weights}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt is not an opdsynth checkpoint"):
        read_checkpoint(tmp_path / "other.pt", mmap=True)
    with pytest.raises(FileNotFoundError, match="--resume checkpoint not found: .*missing"):
        read_checkpoint(tmp_path / "missing", what="--resume checkpoint")


@pytest.mark.parametrize("zip_format", [True, False])
def test_checkpoint_stats_reads_the_normalisation_of_either_file_format(tmp_path, zip_format, monkeypatch):
    """`--pretrained PATH` of an opdsynth checkpoint: its channel mean and std, read memory-mapped from torch's zip
    format and in full from the legacy one (which cannot be mapped); another input is refused by name."""
    from opdsynth.learn.model.opdrcnn import OpdRcnnConfig, checkpoint_stats

    config = OpdRcnnConfig(input="rgbd", channel_mean=(1.0, 2.0, 3.0, 4.0), channel_std=(5.0, 6.0, 7.0, 8.0))
    path = tmp_path / "ckpt.pt"
    torch.save({"model": {"w": torch.ones(2)}, "model_config": config.to_dict()}, path,
               _use_new_zipfile_serialization=zip_format)  # fmt: skip
    mmap_args, real_load = [], torch.load

    def recording_load(*a, **k):
        mmap_args.append(k.get("mmap", False))
        return real_load(*a, **k)

    monkeypatch.setattr(torch, "load", recording_load)
    assert checkpoint_stats(str(path), "rgbd") == ((1.0, 2.0, 3.0, 4.0), (5.0, 6.0, 7.0, 8.0))
    assert mmap_args == ([True] if zip_format else [True, False])  # mapped; the legacy file read in full
    with pytest.raises(ValueError, match="a checkpoint of input 'rgbd', not 'rgb'"):
        checkpoint_stats(str(path), "rgb")
    torch.save({"w": torch.ones(2)}, path)  # a plain state dict: no normalisation to keep
    assert checkpoint_stats(str(path), "rgbd") is None
    assert checkpoint_stats("imagenet", "rgbd") is None
