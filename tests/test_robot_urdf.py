"""Robot model: forward kinematics against three independent references, limits, errors."""

from __future__ import annotations

import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from tests.conftest import REPO
from torchcalli.errors import TorchcalliError
from torchcalli.jobs import store_configs
from torchcalli.robot.config import PANDA_VELOCITY_LIMIT_RAD_S, RobotConfig, as_robot_config
from torchcalli.robot.urdf import default_urdf, load_robot, rpy_to_matrix

# Franka Emika "Robot and interface specifications": joint limits q_min, q_max (rad)
DATASHEET_LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
DATASHEET_UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
# Franka's documented kinematics (modified DH, Craig): a (m), d (m), alpha (rad) per joint,
# then the flange 0.107 m along joint 7's axis
FRANKA_DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
]
FLANGE_D = 0.107
HAND_YAW = -math.pi / 4  # panda_hand_joint: rpy="0 0 -0.785398163397"


def dh_fk(q: np.ndarray) -> np.ndarray:
    """panda_hand pose (4, 4), metres, from Franka's DH table (no URDF involved)."""

    def rot_x(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def rot_z(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def trans(x, y, z):
        T = np.eye(4)
        T[:3, 3] = (x, y, z)
        return T

    T = np.eye(4)
    for (a, d, alpha), theta in zip(FRANKA_DH, q, strict=True):
        T = T @ rot_x(alpha) @ trans(a, 0, 0) @ rot_z(theta) @ trans(0, 0, d)
    return T @ trans(0, 0, FLANGE_D) @ rot_z(HAND_YAW)


def urdf_fk(urdf: Path, link: str, q: np.ndarray) -> np.ndarray:
    """Pose (4, 4), metres, of ``link``: the URDF's joint origins and axes, multiplied in numpy."""
    root = ET.parse(urdf).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain = []
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")
    T, i = np.eye(4), 0
    for joint in reversed(chain):
        origin = joint.find("origin")
        local = np.eye(4)
        local[:3, :3] = Rotation.from_euler(
            "xyz", [float(v) for v in origin.get("rpy").split()]
        ).as_matrix()
        local[:3, 3] = [float(v) for v in origin.get("xyz").split()]
        T = T @ local
        if joint.get("type") == "revolute":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            spin = np.eye(4)
            spin[:3, :3] = Rotation.from_rotvec(axis * q[i]).as_matrix()
            T = T @ spin
            i += 1
    return T


def random_configs(model, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, model.n_joints, generator=g, dtype=torch.float64)
    return model.lower + u * (model.upper - model.lower)


@pytest.fixture(scope="module")
def model():
    return load_robot(RobotConfig())


@pytest.fixture(scope="module")
def bare(model):
    """The same robot with a zero-length brush: the tip is the hand frame."""
    cfg = RobotConfig()
    cfg.brush.length_mm = 0.0
    return load_robot(cfg)


def test_rpy_matches_scipy_extrinsic_xyz():
    rpy = torch.tensor([[0.3, -1.1, 2.5], [math.pi, 0.0, -math.pi / 2]], dtype=torch.float64)
    expected = Rotation.from_euler("xyz", rpy.numpy()).as_matrix()
    assert np.allclose(rpy_to_matrix(rpy).numpy(), expected, atol=1e-12)


def test_fk_matches_franka_dh_table(bare):
    q = random_configs(bare, 8)
    T = bare.fk(q).numpy()
    for k in range(len(q)):
        ref = dh_fk(q[k].numpy())
        assert np.allclose(T[k, :3, 3], 1000 * ref[:3, 3], atol=1e-3)  # mm
        assert np.allclose(T[k, :3, :3], ref[:3, :3], atol=1e-6)


def test_fk_matches_numpy_urdf_chain_with_tool(model):
    q = random_configs(model, 8, seed=1)
    T = model.fk(q).numpy()
    for k in range(len(q)):
        ref = urdf_fk(model.urdf, model.ee_link, q[k].numpy())
        tip = ref[:3, 3] + ref[:3, 2] * 0.2  # the brush: 200 mm along the hand's z axis
        assert np.allclose(T[k, :3, 3], 1000 * tip, atol=1e-3)
        assert np.allclose(T[k, :3, :3], ref[:3, :3], atol=1e-6)


def test_fk_matches_pybullet(bare):
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(bare.urdf), useFixedBase=True, physicsClientId=client)
        names = [
            p.getJointInfo(robot, j, physicsClientId=client)
            for j in range(p.getNumJoints(robot, physicsClientId=client))
        ]
        hand = next(i for i, info in enumerate(names) if info[12].decode() == "panda_hand")
        q = random_configs(bare, 6, seed=2)
        T = bare.fk(q).numpy()
        for k in range(len(q)):
            for j in range(7):
                p.resetJointState(robot, j, float(q[k, j]), physicsClientId=client)
            state = p.getLinkState(
                robot, hand, computeForwardKinematics=True, physicsClientId=client
            )
            pos, quat = np.array(state[4]), np.array(state[5])  # link frame, (x, y, z, w)
            assert np.allclose(T[k, :3, 3], 1000 * pos, atol=1e-3)
            assert np.allclose(T[k, :3, :3], Rotation.from_quat(quat).as_matrix(), atol=1e-6)
    finally:
        p.disconnect(client)


def test_home_is_ready_pose_pointing_down(model):
    T = model.fk(model.home[None])[0]
    assert np.allclose(T[:3, :3].numpy(), np.diag([1.0, -1.0, -1.0]), atol=1e-6)
    # DH by hand at q = (0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4): flange at (0.3069, 0, 0.5903) m
    ref = dh_fk(model.home.numpy())
    assert np.allclose(T[:3, 3].numpy(), 1000 * ref[:3, 3] - [0.0, 0.0, 200.0], atol=1e-3)
    assert abs(ref[0, 3] - 0.30689) < 1e-5 and abs(ref[2, 3] - 0.59028) < 1e-5


def test_limits_are_the_datasheet_soft_limits(model):
    assert model.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert torch.allclose(model.lower, torch.tensor(DATASHEET_LOWER, dtype=torch.float64))
    assert torch.allclose(model.upper, torch.tensor(DATASHEET_UPPER, dtype=torch.float64))
    assert model.velocity_limit.tolist() == PANDA_VELOCITY_LIMIT_RAD_S
    assert bool(((model.home > model.lower) & (model.home < model.upper)).all())


def test_meshes_resolve_and_exist(model):
    links = {m.link for m in model.meshes}
    assert {f"panda_link{i}" for i in range(8)} | {"panda_hand"} <= links
    assert all(m.path.is_file() for m in model.meshes)


def test_own_urdf_by_path(tmp_path):
    shutil.copy(default_urdf(), tmp_path / "panda.urdf")
    (tmp_path / "meshes").symlink_to(default_urdf().parent / "meshes")
    cfg = as_robot_config({"urdf": str(tmp_path / "panda.urdf"), "ee_link": "panda_link8"})
    model = load_robot(cfg)
    assert model.urdf == tmp_path / "panda.urdf" and model.ee_link == "panda_link8"
    assert len(model.meshes) > 0


def test_missing_urdf_names_the_path(tmp_path):
    missing = tmp_path / "nowhere" / "panda.urdf"
    with pytest.raises(TorchcalliError, match="nowhere/panda.urdf"):
        load_robot(as_robot_config({"urdf": str(missing)}))


def test_missing_mesh_names_the_path(tmp_path):
    shutil.copy(default_urdf(), tmp_path / "panda.urdf")  # without its meshes folder
    with pytest.raises(TorchcalliError, match=r"meshes/collision/link0\.obj"):
        load_robot(as_robot_config({"urdf": str(tmp_path / "panda.urdf")}))


def test_bad_links_and_home_are_user_errors():
    with pytest.raises(TorchcalliError, match="ee_link 'flange'"):
        load_robot(as_robot_config({"ee_link": "flange"}))
    with pytest.raises(TorchcalliError, match="panda_joint4"):
        load_robot(as_robot_config({"home_rad": [0.0] * 7}))  # joint 4 must stay below -0.0698
    with pytest.raises(TorchcalliError, match="7 values"):
        load_robot(as_robot_config({"velocity_limit_rad_s": [1.0, 2.0]}))


def test_panda_yaml_matches_the_schema_defaults():
    store_configs()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        composed = compose(config_name="config", overrides=["robot=panda"])
    assert OmegaConf.load(REPO / "conf" / "robot" / "panda.yaml").defaults == ["panda_schema"]
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RobotConfig), composed.robot))
    assert cfg == RobotConfig()
    assert load_robot(cfg).n_joints == 7  # and it builds the robot it describes
    with pytest.raises(TorchcalliError, match="papr"):
        as_robot_config({"papr": {}})
