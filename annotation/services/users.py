"""Users and their roles (Django groups)."""

from __future__ import annotations

from django.contrib.auth.models import Group, User

from ..models import Role


def roles_ensure() -> None:
    for role in Role:
        Group.objects.get_or_create(name=role.value)


def user_create_with_role(
    *, username: str, password: str, role: Role, superuser: bool = False
) -> User:
    """A user in the role's group. Admins manage the studies they own; only a
    ``superuser`` (also staff, for the Django admin) manages every study."""
    roles_ensure()
    user, created = User.objects.get_or_create(username=username)
    if created:
        user.set_password(password)
    if superuser:
        user.is_staff = True
        user.is_superuser = True
    user.save()
    user.groups.add(Group.objects.get(name=role.value))
    return user
