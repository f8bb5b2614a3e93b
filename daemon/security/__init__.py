"""Access control for trusbot: certificates, passwords and zenoh ACL per role
(``trusbot security init DIR``), the identity-in-key command scheme, and the start-up check that
refuses an unprotected non-loopback configuration. See docs/security.md."""

from daemon.security.acl import (
    CommandKeys,
    Identity,
    Role,
    client_acl,
    service_acl,
)
from daemon.security.check import (
    InsecureConfigError,
    SecurityPosture,
    check_secure,
    is_loopback,
    posture,
)
from daemon.security.init import (
    DEFAULT_ENDPOINTS,
    IdentityFiles,
    SecurityInitError,
    SecurityLayout,
    init_security,
)
from protocol.keys import GUIDANCE_COMMANDS, caller_of

__all__ = [
    "DEFAULT_ENDPOINTS",
    "GUIDANCE_COMMANDS",
    "CommandKeys",
    "Identity",
    "IdentityFiles",
    "InsecureConfigError",
    "Role",
    "SecurityInitError",
    "SecurityLayout",
    "SecurityPosture",
    "caller_of",
    "check_secure",
    "client_acl",
    "init_security",
    "is_loopback",
    "posture",
    "service_acl",
]
