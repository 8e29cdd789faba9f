"""What a first start sets up: the admin user and a demo project of synthetic images."""

from __future__ import annotations

import logging

from annotations.schemas import ProjectCreate, Role
from annotations.store import Store

from .config import Settings

log = logging.getLogger("rowdetr.server")

DEMO_PROJECT = "demo"
DEMO_SIZE = (640, 384)


def ensure_admin(store: Store, settings: Settings) -> str | None:
    """Make the admin token work. Returns a newly generated token (to print once), else None."""
    if settings.admin_token:
        store.set_user_token("admin", Role.admin, settings.admin_token)
        return None
    if store.count_users() == 0:
        return store.add_user("admin", Role.admin).token
    return None


def seed_demo_project(store: Store, settings: Settings) -> None:
    """On a fresh data folder, a "demo" project with synthetic field images to try the tool on."""
    if not settings.seed_demo or store.list_projects():
        return
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import encode_image

    project = store.create_project(ProjectCreate(
        name=DEMO_PROJECT, description="Synthetic field images (preset 'mixed') to try RowDetr on."))
    for index in range(settings.demo_images):
        sample = generate("mixed", 7000 + index, DEMO_SIZE)
        store.add_image(project.id, f"demo_{index:03d}.jpg", encode_image(sample.image, ".jpg"))
    log.info("seeded project %r with %d synthetic images", DEMO_PROJECT, settings.demo_images)
