"""Security of a Zenoh link: TLS certificates and user/password authentication.

The settings mirror Zenoh's own configuration keys, so the mapper's ``transport:`` section and the
bridge's JSON5 config (``deploy/zenoh-bridge.json5``) read alike: ``tls.*`` is
``transport/link/tls/*`` and ``auth.*`` is ``transport/auth/usrpwd/*``. A password never sits in
the pipeline config (it is saved with every run): ``auth.password_env`` names the environment
variable that holds it. This module only builds and checks settings; it opens no session.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig

__all__ = ["ZenohAuth", "ZenohTls", "check_endpoints", "security_settings"]

TLS_KEY = "transport/link/tls/"
AUTH_KEY = "transport/auth/usrpwd/"


class ZenohTls(PluginConfig):
    """Certificates of ``tls/`` endpoints (PEM files; Zenoh's ``transport/link/tls`` keys)."""

    root_ca_certificate: str | None = Field(
        None,
        description="CA certificate (PEM) that signed the other side's certificate; needed to connect "
        "to a tls/ endpoint, and on a listener with enable_mtls.",
    )
    listen_certificate: str | None = Field(
        None,
        description="This side's certificate (PEM) on tls/ listen endpoints (its name or IP in the SAN).",
    )
    listen_private_key: str | None = Field(None, description="Private key (PEM) of listen_certificate.")
    enable_mtls: bool = Field(
        False,
        description="Mutual TLS: a listener accepts only peers whose certificate root_ca_certificate signed.",
    )
    connect_certificate: str | None = Field(
        None, description="This side's certificate (PEM) when connecting with mutual TLS."
    )
    connect_private_key: str | None = Field(None, description="Private key (PEM) of connect_certificate.")
    verify_name_on_connect: bool = Field(
        True, description="Check that the listener's certificate names the host connected to."
    )

    @model_validator(mode="after")
    def _pairs(self) -> ZenohTls:
        for cert, key in (
            ("listen_certificate", "listen_private_key"),
            ("connect_certificate", "connect_private_key"),
        ):
            if (getattr(self, cert) is None) != (getattr(self, key) is None):
                given, missing = (cert, key) if getattr(self, cert) is not None else (key, cert)
                raise ValidationError(
                    f"transport.tls.{missing}", None, f"a PEM file path, set together with {given}"
                )
        if self.enable_mtls and self.root_ca_certificate is None:
            raise ValidationError(
                "transport.tls.root_ca_certificate",
                None,
                "the CA that signs peers' certificates (enable_mtls is on)",
            )
        return self

    @property
    def files(self) -> dict[str, str]:
        """The PEM files set, by field name."""
        names = (
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
            "connect_certificate",
            "connect_private_key",
        )
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


class ZenohAuth(PluginConfig):
    """User/password authentication of the Zenoh session (Zenoh's ``transport/auth/usrpwd`` keys)."""

    user: str | None = Field(None, description="User name this side presents when it connects.")
    password_env: str | None = Field(
        None,
        description="Environment variable holding the password of user (e.g. set by systemd's "
        "EnvironmentFile).",
    )
    dictionary_file: str | None = Field(
        None,
        description="File of 'user:password' lines a listener accepts; with it set, peers without a listed "
        "user and password are refused.",
    )

    @model_validator(mode="after")
    def _user_password(self) -> ZenohAuth:
        if (self.user is None) != (self.password_env is None):
            given, missing = ("user", "password_env") if self.user is not None else ("password_env", "user")
            raise ValidationError(f"transport.auth.{missing}", None, f"set together with auth.{given}")
        if self.user is not None and (not self.user or ":" in self.user):
            raise ValidationError("transport.auth.user", self.user, "a non-empty user name without ':'")
        return self


def check_endpoints(tls: ZenohTls | None, connect: Sequence[str], listen: Sequence[str]) -> None:
    """Check that endpoints and certificates agree, so that a link never silently runs in clear
    or fails its handshake for want of a certificate.

    Raises:
        ValidationError: naming ``transport.listen``, ``transport.connect`` or the missing
            ``transport.tls`` field.
    """
    tls_listen = [e for e in listen if e.startswith("tls/")]
    tls_connect = [e for e in connect if e.startswith("tls/")]
    if tls_listen and (tls is None or tls.listen_certificate is None):
        raise ValidationError(
            "transport.tls.listen_certificate",
            None,
            f"this side's certificate and key to listen on {tls_listen}",
        )
    if tls_connect and (tls is None or tls.root_ca_certificate is None):
        raise ValidationError(
            "transport.tls.root_ca_certificate",
            None,
            f"the CA that signed the listener's certificate to connect to {tls_connect}",
        )
    if tls is not None and tls.enable_mtls and tls_connect and tls.connect_certificate is None:
        raise ValidationError(
            "transport.tls.connect_certificate",
            None,
            f"this side's certificate for mutual TLS to {tls_connect}",
        )
    if tls is not None and tls.files and not (tls_listen or tls_connect):
        raise ValidationError(
            "transport.connect",
            list(connect) + list(listen),
            "a tls/ endpoint (transport.tls is set, but every link would be plain TCP)",
        )


def security_settings(
    tls: ZenohTls | None,
    auth: ZenohAuth | None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    environ: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Zenoh config keys (``transport/...``) and values for ``tls`` and ``auth``, once the files
    they name exist and the password variable is set.

    Args:
        tls: certificate settings, or None for plain links.
        auth: user/password settings, or None for none.
        connect: endpoints this side connects to (``tls/host:port``, ``tcp/...``).
        listen: endpoints this side listens on.
        environ: where ``auth.password_env`` is looked up (``os.environ`` by default).

    Raises:
        ValidationError: naming the field and the path of a file that does not exist, or the
            variable of ``auth.password_env`` that is not set; or any :func:`check_endpoints` error.
    """
    check_endpoints(tls, connect, listen)
    out: dict[str, Any] = {}
    if tls is not None:
        for name, path in tls.files.items():
            out[TLS_KEY + name] = _existing_file(f"transport.tls.{name}", path)
        out[TLS_KEY + "enable_mtls"] = tls.enable_mtls
        out[TLS_KEY + "verify_name_on_connect"] = tls.verify_name_on_connect
    if auth is not None:
        if auth.dictionary_file is not None:
            out[AUTH_KEY + "dictionary_file"] = _existing_file(
                "transport.auth.dictionary_file", auth.dictionary_file
            )
        if auth.user is not None:
            env = os.environ if environ is None else environ
            password = env.get(str(auth.password_env), "")
            if not password:
                raise ValidationError(
                    "transport.auth.password_env",
                    auth.password_env,
                    "the name of a set, non-empty environment variable holding the password",
                )
            out[AUTH_KEY + "user"] = auth.user
            out[AUTH_KEY + "password"] = password
    return out


def _existing_file(field: str, path: str) -> str:
    p = Path(path).expanduser()
    if not p.is_file():
        raise ValidationError(field, str(p), "an existing file (there is none at that path)")
    return str(p.resolve())
