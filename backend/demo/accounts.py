"""The demo's accounts: one user per role, named after it, with a fresh password each run.

The demo's store is new every time it starts, so its users are too; their passwords are
printed once at start-up (and kept nowhere but the argon2id hashes) so a visitor can sign in as
a supervisor, an operator, a manager or an admin and see what each may do.
"""

from __future__ import annotations

from backend.store.schema import ROLE_NAMES
from backend.store.users import UserRegistry, new_password


def demo_accounts(users: UserRegistry) -> dict[str, str]:
    """Add user ``<role>`` for every role; their passwords, by user name."""
    passwords = {}
    for role in ROLE_NAMES:
        password = new_password()
        users.add(role, role, password)
        passwords[role] = password
    return passwords
