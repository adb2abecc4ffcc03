"""Configuration of the archive service (environment variables ``CODESHARP_ARCHIVE_*``)."""

import ipaddress

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from codesharp.clients.signing import WINDOW_S
from codesharp.schemas.archive import MAX_WRITE_BYTES

LOOPBACK_NAMES = {"localhost", "ip6-localhost"}
MIN_TOKEN_CHARS = 32  # codesharp run makes 48 (secrets.token_hex(24))


class ArchiveSettings(BaseSettings):
    """Settings of one archive service process."""

    model_config = SettingsConfigDict(env_prefix="CODESHARP_ARCHIVE_", extra="ignore")

    db: str = Field(description="Database URL: sqlite:///PATH or postgresql+psycopg://...")
    token: SecretStr | None = Field(
        default=None,
        description="The write token (CODESHARP_ARCHIVE_TOKEN): every write is signed under a key "
        "derived from it (codesharp.clients.signing) or, by hand, carries it as a bearer token. "
        "Without one the service serves on loopback only.",
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8600, ge=0, le=65535)
    max_body_bytes: int = Field(
        default=MAX_WRITE_BYTES,
        ge=1024,
        description="Largest request body (default: the largest valid skill write, "
        "codesharp.schemas.archive.MAX_WRITE_BYTES). A lower one refuses the biggest certified "
        "skills with 413; a run records that as the proposal's failure and goes on.",
    )
    signature_window_s: float = Field(
        default=WINDOW_S,
        gt=0,
        le=3600,
        description="How far a signed write's timestamp may lie from this server's clock "
        "(CODESHARP_ARCHIVE_SIGNATURE_WINDOW_S); the clocks of the run and the archive must agree to within it.",
    )
    max_import_bytes: int = Field(default=256 << 20, ge=1024, description="Largest import body.")
    trusted_hosts: str = Field(
        default="127.0.0.1,localhost,[::1]",
        description="Comma-separated names the Host header may carry (CODESHARP_ARCHIVE_TRUSTED_HOSTS); "
        "any other is refused with 400, so a page on another site cannot read the archive through "
        "DNS rebinding. Add the names clients use when serving beyond loopback.",
    )
    bearer: bool = Field(
        default=False,
        description="Also take writes by hand that carry the token as 'Authorization: Bearer' "
        "(CODESHARP_ARCHIVE_BEARER=1); off by default, so every write is signed, as the typed client signs.",
    )
    docs: bool = Field(
        default=False,
        description="Serve the interactive API docs at /docs and /redoc (CODESHARP_ARCHIVE_DOCS=1); they "
        "load Swagger UI and ReDoc from a third-party CDN, so they are off unless asked for. "
        "/openapi.json is always served.",
    )
    require_key_id: str | None = Field(
        default=None,
        pattern=r"^[0-9a-f]{16}$",
        description="Refuse skill versions whose certificate is not under this sandbox key id "
        "(codesharp.sharp.acceptance.key_id; CODESHARP_ARCHIVE_REQUIRE_KEY_ID).",
    )

    @field_validator("token")
    @classmethod
    def _token_not_blank(cls, token: SecretStr | None) -> SecretStr | None:
        if token is not None and not token.get_secret_value().strip():
            return None
        return token

    def host_names(self) -> list[str]:
        return [name.strip() for name in self.trusted_hosts.split(",") if name.strip()]

    def check_bind(self) -> None:
        """Refuse to serve beyond loopback without a write token of at least
        :data:`MIN_TOKEN_CHARS` characters."""
        if is_loopback(self.host):
            return
        if self.token is None:
            raise ValueError(
                f"refusing to serve on {self.host!r} without a write token: set "
                "CODESHARP_ARCHIVE_TOKEN, or bind to 127.0.0.1"
            )
        if len(self.token.get_secret_value()) < MIN_TOKEN_CHARS:
            raise ValueError(
                f"refusing to serve on {self.host!r} with a write token of fewer than {MIN_TOKEN_CHARS} characters: "
                "make one with: python -c 'import secrets; print(secrets.token_hex(24))'"
            )

    def warnings(self) -> list[str]:
        """What is allowed on loopback but would be refused beyond it."""
        if self.token is not None and len(self.token.get_secret_value()) < MIN_TOKEN_CHARS:
            return [f"the write token has fewer than {MIN_TOKEN_CHARS} characters: accepted on loopback only"]
        return []


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
