"""Zenoh links with TLS and user/password authentication, over real sessions on loopback.

Every test makes its own certificate authority and a leaf certificate for 127.0.0.1 and
localhost. A link that is misconfigured fails silently (Zenoh keeps retrying), so each test
asserts that frames arrive where they should, and that nothing, not even a session, reaches a
peer with the wrong password or a certificate from another authority.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.transport.zenoh_security import ZenohAuth, ZenohTls, security_settings
from octosplat.transport.zenoh_transport import ZenohTransport

pytest.importorskip("zenoh")
x509 = pytest.importorskip("cryptography.x509")
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import NameOID  # noqa: E402

PASSWORD_ENV = "OCTOSPLAT_TEST_ZENOH_PASSWORD"


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> str:
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    return str(path)


def _write_cert(path: Path, cert: x509.Certificate) -> str:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return str(path)


def _authority(folder: Path, name: str) -> dict[str, str]:
    """A CA and a leaf certificate it signed for localhost / 127.0.0.1: PEM paths by role."""
    now = datetime.datetime.now(datetime.timezone.utc)
    valid = dict(
        not_valid_before=now - datetime.timedelta(minutes=5), not_valid_after=now + datetime.timedelta(days=1)
    )
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} test CA")])
    usage = dict.fromkeys(
        ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement", "encipher_only"),
        False,
    )
    ca = (
        x509.CertificateBuilder(subject_name=ca_name, issuer_name=ca_name, public_key=ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid["not_valid_before"])
        .not_valid_after(valid["not_valid_after"])
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True, decipher_only=False, **usage
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    leaf_key = ec.generate_private_key(ec.SECP256R1())
    san = x509.SubjectAlternativeName(
        [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    )
    leaf = (
        x509.CertificateBuilder(
            subject_name=x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]),
            issuer_name=ca_name,
            public_key=leaf_key.public_key(),
        )
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid["not_valid_before"])
        .not_valid_after(valid["not_valid_after"])
        .add_extension(san, critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    return {
        "ca": _write_cert(folder / f"{name}_ca.pem", ca),
        "cert": _write_cert(folder / f"{name}_leaf.pem", leaf),
        "key": _write_key(folder / f"{name}_leaf.key", leaf_key),
    }


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pki")
    users = folder / "users.txt"
    users.write_text("mapper:right-password\n")
    return {"good": _authority(folder, "good"), "evil": _authority(folder, "evil"), "users": str(users)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(i: int) -> Frame:
    rng = np.random.default_rng(i)
    H, W = 24, 32
    return Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 1.0, (H, W)).astype(np.float32),
        intrinsics=CameraIntrinsics(W, H, 30.0, 30.0, 16.0, 12.0),
        T_world_cam=look_at([0.1 * i, -0.5, 0.6], [0.1 * i, 0.0, 0.5]),
        timestamp=1.0 + 0.1 * i,
    )


def _robot(pki, port: int, mtls: bool = False, users: bool = True) -> ZenohTransport:
    """The listening side (the bridge's role): a tls/ listener with the good leaf certificate."""
    good = pki["good"]
    tls = ZenohTls(
        listen_certificate=good["cert"],
        listen_private_key=good["key"],
        root_ca_certificate=good["ca"] if mtls else None,
        enable_mtls=mtls,
    )
    auth = ZenohAuth(dictionary_file=pki["users"]) if users else None
    return ZenohTransport(
        ZenohTransport.Config(listen=[f"tls/127.0.0.1:{port}"], connect=[], tls=tls, auth=auth)
    )


def _mapper(endpoint: str, ca: str, user: str | None = "mapper", **tls) -> ZenohTransport:
    auth = ZenohAuth(user=user, password_env=PASSWORD_ENV) if user else None
    return ZenohTransport(
        ZenohTransport.Config(connect=[endpoint], tls=ZenohTls(root_ca_certificate=ca, **tls), auth=auth)
    )


def _stream_until(robot: ZenohTransport, mapper: ZenohTransport, seconds: float) -> list[tuple[Frame, Frame]]:
    """Publish frames every 0.1 s for up to ``seconds``; the (sent, received) pairs, stopping at
    the third frame received."""
    pairs, i = [], 0
    deadline = time.monotonic() + seconds
    sent: dict[int, Frame] = {}
    while time.monotonic() < deadline and len(pairs) < 3:
        sent[i] = f = _frame(i)
        robot.publish_frame(f)
        i += 1
        got = mapper.next_frame(timeout=0.1)
        if got is not None:
            match = min(sent.values(), key=lambda s: abs(s.timestamp - got.timestamp))
            pairs.append((match, got))
    return pairs


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost"])
def test_frames_arrive_intact_over_tls_with_a_password(pki, monkeypatch, host):
    monkeypatch.setenv(PASSWORD_ENV, "right-password")
    port = _free_port()
    robot = _robot(pki, port)
    mapper = _mapper(f"tls/{host}:{port}", pki["good"]["ca"])
    try:
        pairs = _stream_until(robot, mapper, 15.0)
        assert len(pairs) == 3, mapper.stats
        for sent, got in pairs:
            np.testing.assert_array_equal(sent.rgb, got.rgb)
            np.testing.assert_array_equal(sent.depth, got.depth)
            np.testing.assert_allclose(sent.T_world_cam, got.T_world_cam, atol=1e-9)
        assert list(mapper.session.info.peers_zid()) == [robot.session.info.zid()]
    finally:
        mapper.close()
        robot.close()


@pytest.mark.parametrize(
    "case",
    ["wrong password", "unknown user", "no credentials", "untrusted CA", "plain tcp to the tls port"],
)
def test_a_peer_with_wrong_credentials_or_ca_gets_nothing(pki, monkeypatch, case):
    monkeypatch.setenv(PASSWORD_ENV, "right-password")
    port = _free_port()
    robot = _robot(pki, port)
    good = _mapper(f"tls/127.0.0.1:{port}", pki["good"]["ca"])
    try:
        assert len(_stream_until(robot, good, 15.0)) == 3, good.stats  # the listener works
        good.close()
        if case == "wrong password":
            monkeypatch.setenv(PASSWORD_ENV, "wrong-password")
            bad = _mapper(f"tls/127.0.0.1:{port}", pki["good"]["ca"])
        elif case == "unknown user":
            bad = _mapper(f"tls/127.0.0.1:{port}", pki["good"]["ca"], user="intruder")
        elif case == "no credentials":
            bad = _mapper(f"tls/127.0.0.1:{port}", pki["good"]["ca"], user=None)
        elif case == "untrusted CA":
            bad = _mapper(f"tls/127.0.0.1:{port}", pki["evil"]["ca"])
        else:
            bad = ZenohTransport(
                ZenohTransport.Config(
                    connect=[f"tcp/127.0.0.1:{port}"],
                    auth=ZenohAuth(user="mapper", password_env=PASSWORD_ENV),
                )
            )
        try:
            assert _stream_until(robot, bad, 3.0) == []
            assert bad.stats["frames"] == 0 and list(bad.session.info.peers_zid()) == []
            assert list(robot.session.info.peers_zid()) == []
        finally:
            bad.close()
    finally:
        good.close()
        robot.close()


def test_mutual_tls_admits_only_peers_with_a_certificate_of_the_ca(pki, monkeypatch):
    port = _free_port()
    robot = _robot(pki, port, mtls=True, users=False)
    endpoint = f"tls/127.0.0.1:{port}"
    try:
        anonymous = _mapper(endpoint, pki["good"]["ca"], user=None)
        try:
            assert _stream_until(robot, anonymous, 3.0) == []
        finally:
            anonymous.close()
        evil = pki["evil"]
        forged = _mapper(
            endpoint, pki["good"]["ca"], user=None, enable_mtls=True,
            connect_certificate=evil["cert"], connect_private_key=evil["key"],
        )  # fmt: skip
        try:
            assert _stream_until(robot, forged, 3.0) == []
        finally:
            forged.close()
        good = pki["good"]
        admitted = _mapper(
            endpoint, good["ca"], user=None, enable_mtls=True,
            connect_certificate=good["cert"], connect_private_key=good["key"],
        )  # fmt: skip
        try:
            assert len(_stream_until(robot, admitted, 15.0)) == 3, admitted.stats
        finally:
            admitted.close()
    finally:
        robot.close()


# -- config errors: each names the field (and the path of a missing file) -------------------------


def test_a_missing_certificate_file_names_the_field_and_path(pki, tmp_path):
    missing = tmp_path / "nowhere" / "ca.pem"
    cfg = ZenohTransport.Config(
        connect=[f"tls/127.0.0.1:{_free_port()}"], tls=ZenohTls(root_ca_certificate=str(missing))
    )
    with pytest.raises(ValidationError, match="transport.tls.root_ca_certificate") as e:
        ZenohTransport(cfg)
    assert str(missing) in str(e.value)
    tls = ZenohTls(listen_certificate=pki["good"]["cert"], listen_private_key=str(tmp_path / "key.pem"))
    with pytest.raises(ValidationError, match="transport.tls.listen_private_key") as e:
        security_settings(tls, None, listen=["tls/127.0.0.1:7447"])
    assert str(tmp_path / "key.pem") in str(e.value)
    with pytest.raises(ValidationError, match="transport.auth.dictionary_file"):
        security_settings(None, ZenohAuth(dictionary_file=str(tmp_path / "users.txt")))


def test_an_unset_password_variable_names_the_field(monkeypatch):
    monkeypatch.delenv(PASSWORD_ENV, raising=False)
    auth = ZenohAuth(user="mapper", password_env=PASSWORD_ENV)
    with pytest.raises(ValidationError, match="transport.auth.password_env") as e:
        security_settings(None, auth, connect=["tcp/127.0.0.1:7447"])
    assert PASSWORD_ENV in str(e.value)
    settings = security_settings(None, auth, environ={PASSWORD_ENV: "pw"})
    assert settings == {"transport/auth/usrpwd/user": "mapper", "transport/auth/usrpwd/password": "pw"}


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(connect=["tls/127.0.0.1:7447"]), "transport.tls.root_ca_certificate"),
        (dict(connect=[], listen=["tls/127.0.0.1:7447"]), "transport.tls.listen_certificate"),
        (dict(tls=ZenohTls(root_ca_certificate="/ca.pem")), "transport.connect"),  # tcp/ only: in clear
        (dict(tls={"listen_certificate": "/leaf.pem"}), "transport.tls.listen_private_key"),
        (dict(tls={"enable_mtls": True}), "transport.tls.root_ca_certificate"),
        (
            dict(connect=["tls/127.0.0.1:7447"], tls={"root_ca_certificate": "/ca.pem", "enable_mtls": True}),
            "transport.tls.connect_certificate",
        ),
        (dict(auth={"user": "mapper"}), "transport.auth.password_env"),
        (dict(auth={"user": "a:b", "password_env": "X"}), "transport.auth.user"),
    ],
)
def test_inconsistent_security_settings_are_config_errors(kwargs, field):
    from pydantic import ValidationError as PydanticError

    with pytest.raises(PydanticError, match=field.replace(".", r"\.")):
        ZenohTransport.Config(**kwargs)


def test_the_defaults_stay_on_plain_loopback():
    cfg = ZenohTransport.Config()
    assert cfg.tls is None and cfg.auth is None
    assert cfg.connect == ["tcp/127.0.0.1:7447"] and cfg.listen == [] and not cfg.multicast_scouting
    assert security_settings(cfg.tls, cfg.auth, cfg.connect, cfg.listen) == {}


# -- deploy/zenoh-bridge-tls.json5: the bridge's side of the same link ---------------------------


def test_the_tls_bridge_config_admits_the_mapper_config_it_documents(pki, monkeypatch):
    """deploy/zenoh-bridge-tls.json5, with this test's files and port, serves a mapper configured
    as its header says: same Zenoh key names, same topics as the plain bridge config."""
    import zenoh

    from octosplat.io.bag_topics import BagTopics
    from octosplat.io.ros_messages import frame_messages, typestore
    from octosplat.transport.zenoh_transport import topic_key

    deploy = Path(__file__).resolve().parents[2] / "deploy"
    plain = zenoh.Config.from_file(str(deploy / "zenoh-bridge.json5"))
    bridge_cfg = zenoh.Config.from_file(str(deploy / "zenoh-bridge-tls.json5"))
    assert json.loads(bridge_cfg.get_json("plugins")) == json.loads(plain.get_json("plugins"))
    assert all(e.startswith("tls/") for e in json.loads(bridge_cfg.get_json("listen/endpoints")))
    tls_set = {k for k, v in json.loads(bridge_cfg.get_json("transport/link/tls")).items() if v is not None}
    assert {"listen_certificate", "listen_private_key"} <= tls_set <= set(ZenohTls.model_fields)
    assert json.loads(bridge_cfg.get_json("transport/auth/usrpwd/dictionary_file"))

    port = _free_port()
    good = pki["good"]
    for key, value in {
        "listen/endpoints": [f"tls/127.0.0.1:{port}"],
        "transport/link/tls/listen_certificate": good["cert"],
        "transport/link/tls/listen_private_key": good["key"],
        "transport/auth/usrpwd/dictionary_file": pki["users"],
    }.items():
        bridge_cfg.insert_json5(key, json.dumps(value))
    bridge = zenoh.open(bridge_cfg)
    monkeypatch.setenv(PASSWORD_ENV, "right-password")
    mapper = _mapper(f"tls/127.0.0.1:{port}", good["ca"])
    ts, topics = typestore(), BagTopics()
    try:
        got, deadline, i = None, time.monotonic() + 15.0, 0
        while got is None and time.monotonic() < deadline:
            for topic, msg in frame_messages(_frame(i), topics, 1_000_000_000 + i * 100_000_000):
                if topic in (topics.color, topics.depth, topics.camera_info, topics.pose):
                    bridge.put(topic_key("", topic), bytes(ts.serialize_cdr(msg, msg.__msgtype__)))
            i += 1
            got = mapper.next_frame(timeout=0.2)
        assert got is not None, mapper.stats
        np.testing.assert_array_equal(got.rgb, _frame(round((got.timestamp - 1.0) / 0.1)).rgb)
    finally:
        mapper.close()
        bridge.close()
