"""All database access of the labeling server: users, projects, images, annotations, predictions, jobs.

The store knows nothing of HTTP. Every public method is one short transaction and returns the typed
objects of `annotations.schemas`. Three guarantees hold on SQLite and PostgreSQL alike, under any
number of threads or server processes:

- An annotation is saved by compare-and-swap on the image's version: a client that edited version 4
  cannot overwrite version 5 someone else saved meanwhile (`VersionConflict`). Every revision is kept.
- "Next image" hands an image to one labeler at a time (a hold that expires).
- A project has at most one active pre-label job, and a job writes each image at most once: the
  image's new revision and the job's cursor commit together, so a job resumed after a crash goes on
  after the last image it finished.

A pre-label job never changes or removes a row a person made (source human or edited): it replaces
the model's rows only.
"""

from __future__ import annotations

import hashlib
import secrets
from collections import defaultdict
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import and_, bindparam, case, delete, func, insert, or_, select, tuple_, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from .changes import best_offer, image_changes, job_offer, prediction_offer, summarize
from .db import (
    ACTIVE_JOB_STATUSES,
    AUTOCOMMIT_OPTION,
    WRITE_OPTION,
    Base,
    ImageRecord,
    JobRecord,
    MembershipRecord,
    PredictionRecord,
    ProjectRecord,
    RevisionRecord,
    SessionRecord,
    UncertaintyRecord,
    UserRecord,
    make_engine,
)
from .images import MAX_BYTES, MAX_PIXELS, ImageFiles, ImageInfo, inspect_image
from .leases import Leases
from .migrate import upgrade
from .schemas import (
    DEFAULT_THRESHOLD,
    Annotation,
    Image,
    ImagePage,
    Job,
    JobStatus,
    Member,
    ModelChanges,
    NewUser,
    Pin,
    PredictedRow,
    PredictResponse,
    PrelabelRequest,
    Project,
    ProjectCreate,
    Revision,
    Role,
    Row,
    RowSource,
    Status,
    User,
)

#: A session's idle clock is written at most this often (a write per request would queue every reader).
SESSION_RENEW_EVERY = timedelta(seconds=60)
MAX_JOB_MESSAGES = 20  # a job keeps its last 20 error messages
#: Statuses only a person gives: a job visits these images only with overwrite_human.
HUMAN_STATUSES = (Status.in_progress, Status.submitted, Status.reviewed, Status.rejected)
#: Saving with one of these hands the image back (the labeler is done with it).
RELEASING_STATUSES = (Status.submitted, Status.reviewed, Status.rejected)

# The hottest reads' statements (Store._rows), built once, their values bound by name.
USERS, SESSIONS, MEMBERSHIPS = UserRecord.__table__, SessionRecord.__table__, MembershipRecord.__table__
USER_BY_TOKEN = select(USERS).where(USERS.c.token_sha256 == bindparam("token_sha256"),
                                    USERS.c.token_revoked_at.is_(None))
SESSION_USER = (select(USERS, SESSIONS.c.id.label("session_id"), SESSIONS.c.last_seen_at, SESSIONS.c.expires_at)
                .join(SESSIONS, SESSIONS.c.user_id == USERS.c.id)
                .where(SESSIONS.c.sid_sha256 == bindparam("sid_sha256"), USERS.c.token_revoked_at.is_(None)))
MEMBER_ROLE = select(MEMBERSHIPS.c.role).where(MEMBERSHIPS.c.user_id == bindparam("user_id"),
                                               MEMBERSHIPS.c.project_id == bindparam("project_id"))
IMAGES, JOBS, PREDICTIONS = ImageRecord.__table__, JobRecord.__table__, PredictionRecord.__table__
JOB_BY_ID = select(JOBS).where(JOBS.c.id == bindparam("id"))
IMAGE_BY_ID = select(IMAGES).where(IMAGES.c.id == bindparam("id"))
FILES_OF_IMAGES = select(IMAGES.c.id, IMAGES.c.sha256, IMAGES.c.extension).where(
    IMAGES.c.id.in_(bindparam("ids", expanding=True)))
PREDICTIONS_OF_IMAGES = select(PREDICTIONS).where(PREDICTIONS.c.image_id.in_(bindparam("ids", expanding=True)),
                                                  PREDICTIONS.c.model_version == bindparam("model_version"))
PREDICTION_OR_FILE = (
    select(IMAGES.c.sha256, IMAGES.c.extension, PREDICTIONS.c.id.label("prediction_id"), PREDICTIONS.c.model_version,
           PREDICTIONS.c.elapsed_ms, PREDICTIONS.c.rows)
    .outerjoin(PREDICTIONS, and_(PREDICTIONS.c.image_id == IMAGES.c.id,
                                 PREDICTIONS.c.model_version == bindparam("model_version")))
    .where(IMAGES.c.id == bindparam("id")))
JOB_CANDIDATES = (  # a pre-label job's next images: after its cursor, up to its newest, in the statuses it visits
    select(IMAGES)
    .where(IMAGES.c.project_id == bindparam("project_id"), IMAGES.c.id > bindparam("after"),
           IMAGES.c.id <= bindparam("last"), IMAGES.c.status.in_(bindparam("statuses", expanding=True)))
    .order_by(IMAGES.c.id).limit(bindparam("limit")))

# A save's two statements, in its write transaction: the version bump, then the new revision. The bump's
# WHERE is every check a save must pass (the base version, the review lock, another user's hold), so that
# a review or a hold landing between a route's checks and the write cannot be overtaken; when it matches
# nothing, a locked read of the image says which check failed. A status that hands the image back also
# releases its hold, a take-over moves the hold to the saver. The bump also keeps what a reviewer is
# shown: a submission names its submitter, and a save's seconds count as labeling time while the image
# is with its labelers (not yet submitted or reviewed: the SET reads the status as it was before).
REVISIONS = RevisionRecord.__table__
WITH_LABELERS = IMAGES.c.status.notin_([Status.submitted.value, Status.reviewed.value])
LABELING_SECONDS = case((WITH_LABELERS, bindparam("seconds", type_=sa.Float)), else_=0.0)
SUBMITTER = case((bindparam("new_status") == Status.submitted.value, bindparam("user")),
                 else_=IMAGES.c.submitted_by)
BASE_PINS = select(REVISIONS.c.pins).where(REVISIONS.c.image_id == bindparam("image_id"),
                                           REVISIONS.c.version == bindparam("base"))
UNLOCKED = or_(IMAGES.c.status != Status.reviewed.value, bindparam("may_change_reviewed", type_=sa.Boolean))
NOT_HELD_BY_OTHER = or_(bindparam("ignore_holds", type_=sa.Boolean), IMAGES.c.held_by.is_(None),
                        IMAGES.c.held_by == bindparam("user"), IMAGES.c.held_until.is_(None),
                        IMAGES.c.held_until <= bindparam("now"))
BUMP_VERSION = (update(IMAGES).where(IMAGES.c.id == bindparam("image_id"), IMAGES.c.version == bindparam("base"),
                                     UNLOCKED, NOT_HELD_BY_OTHER)
                .values(version=IMAGES.c.version + 1, status=bindparam("new_status"), submitted_by=SUBMITTER,
                        active_seconds=IMAGES.c.active_seconds + LABELING_SECONDS))
BUMP_VERSION_AND_RELEASE = BUMP_VERSION.values(held_by=None, held_until=None)
BUMP_VERSION_AND_HOLD = BUMP_VERSION.values(held_by=bindparam("user"), held_until=bindparam("held_until"))
INSERT_REVISION = insert(REVISIONS)


def may_change_reviewed(role: Role | None) -> bool:
    """A reviewed image is a reviewer's verdict: only a reviewer or admin may change it (None: the server's own
    writes, such as imports, which their route already limits to reviewers)."""
    return role is None or role.rank >= Role.reviewer.rank


class StoreError(Exception):
    """Base of the store's own errors."""


class NotFound(StoreError):  # noqa: N818
    """A project, image, revision, job or user that does not exist."""


class Duplicate(StoreError):  # noqa: N818
    """A name (project, user) or token that is already taken."""


class VersionConflict(StoreError):  # noqa: N818
    """The annotation changed since the client read it; `current` is what is stored now."""

    def __init__(self, current: Annotation):
        super().__init__(f"image {current.image_id} is at version {current.version}, saved by {current.updated_by}")
        self.current = current


class HeldByOther(StoreError):  # noqa: N818
    """Another user holds the image (they took it with "next" and their hold has not expired)."""


class ReviewLocked(StoreError):  # noqa: N818
    """The image is reviewed and the saver's role may not change a reviewed image."""


class JobBusy(StoreError):  # noqa: N818
    """The project already has a queued or running job: `job`."""

    def __init__(self, job: Job):
        super().__init__(f"project {job.project_id} already has {job.status.value} job {job.id}")
        self.job = job


def prelabel_statuses(params: PrelabelRequest) -> tuple[Status, ...]:
    """The image statuses a pre-label job visits.

    Unlabeled images always; images holding model rows only (prelabeled) unless only_unlabeled;
    images people worked on only with overwrite_human (which includes the prelabeled ones too: a job
    allowed to refresh the model rows of human work may refresh model-only images).
    """
    statuses = [Status.unlabeled]
    if not params.only_unlabeled or params.overwrite_human:
        statuses.append(Status.prelabeled)
    if params.overwrite_human:
        statuses.extend(HUMAN_STATUSES)
    return tuple(statuses)


def merge_model_rows(current: list[Row], model_rows: list[Row]) -> list[Row]:
    """Every row a person made, exactly as it is, then the new model rows (the old ones are dropped)."""
    kept = [row for row in current if row.source != RowSource.model]
    # a copy only where the source must change: model_copy is slow enough to dominate a batch's write
    return kept + [row if row.source == RowSource.model else row.model_copy(update={"source": RowSource.model})
                   for row in model_rows]


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _now() -> datetime:
    return datetime.now(UTC)


class Store:
    def __init__(self, url: str, image_root: Path, *, max_bytes: int = MAX_BYTES, max_pixels: int = MAX_PIXELS):
        self.engine = make_engine(url)
        memberships_existed = sa.inspect(self.engine).has_table(MembershipRecord.__tablename__)
        Base.metadata.create_all(self.engine)
        upgrade(self.engine)  # tables made by an earlier version get what has been added since
        self.files = ImageFiles(Path(image_root))
        self.max_bytes = max_bytes  # per upload
        self.max_pixels = max_pixels  # per image
        self._read = sessionmaker(self.engine, expire_on_commit=False)
        # Writes start with BEGIN IMMEDIATE on SQLite (see annotations.db); on PostgreSQL nothing differs.
        self._write = sessionmaker(self.engine.execution_options(**{WRITE_OPTION: True}), expire_on_commit=False)
        # The hottest reads are one statement each: no session, and on SQLite no BEGIN (annotations.db).
        self._hot_reads = self.engine.execution_options(**{AUTOCOMMIT_OPTION: True})
        if not memberships_existed:
            self._grant_existing_projects()

    def _grant_existing_projects(self) -> None:
        """A database from before project membership: every user keeps the projects they could see.

        Each non-admin user becomes a member of every existing project with their own role, so an
        upgrade takes nobody's work away; new projects are then given out one by one.
        """
        with self._write.begin() as s:
            s.execute(insert(MembershipRecord.__table__).from_select(
                ["project_id", "user_id", "role"],
                select(ProjectRecord.id, UserRecord.id, UserRecord.role).join(UserRecord, sa.true())  # every pair
                .where(UserRecord.role != Role.admin.value)))

    def _rows(self, statement: sa.Executable, **params: object) -> list[sa.Row]:
        """The rows of one of the module's prebuilt statements, on a pooled connection of its own."""
        with self._hot_reads.connect() as connection:
            return connection.execute(statement, params).all()

    @property
    def kind(self) -> str:
        """Which database this is ("sqlite" or "postgresql"), for the health check."""
        return self.engine.dialect.name

    def close(self) -> None:
        """Close every pooled connection (a test can then drop its database)."""
        self.engine.dispose()

    # --------------------------------------------------------------------------------------------
    # Users

    def add_user(self, name: str, role: Role) -> NewUser:
        """Create a user with a fresh random token; the token is shown here once and only its hash is kept."""
        token = secrets.token_urlsafe(24)
        try:
            with self._write.begin() as s:
                record = UserRecord(name=name, role=role.value, token_sha256=token_hash(token), created_at=_now())
                s.add(record)
                s.flush()
                user = _user(record)
        except IntegrityError:
            raise Duplicate(f"name: user {name!r} already exists") from None
        return NewUser(user=user, token=token)

    def set_user_token(self, name: str, role: Role, token: str) -> User:
        """Make `token` (e.g. ROWDETR_ADMIN_TOKEN) log in as `name` with `role`, creating the user if needed."""
        if not token:
            raise ValueError("a token must not be empty")
        for _ in range(3):  # a concurrent first start may create the same user: then update it
            try:
                with self._write.begin() as s:
                    record = s.scalars(select(UserRecord).where(UserRecord.name == name).with_for_update()).first()
                    if record is None:
                        record = UserRecord(name=name, created_at=_now())
                        s.add(record)
                    record.role = role.value
                    record.token_sha256 = token_hash(token)
                    record.token_revoked_at = None
                    s.flush()
                    return _user(record)
            except IntegrityError:
                with self._read() as s:
                    owner = s.scalars(select(UserRecord).where(UserRecord.token_sha256 == token_hash(token))).first()
                    if owner is not None and owner.name != name:
                        raise Duplicate(f"that token already belongs to user {owner.name!r}") from None
        raise StoreError(f"could not set the token of user {name!r}")

    def user_for_token(self, token: str) -> User | None:
        """Authenticate a request: the user whose unrevoked token hashes to the stored hash, else None.

        One indexed read; the server remembers its answer for at most `--token-cache-seconds`.
        """
        if not token:
            return None
        records = self._rows(USER_BY_TOKEN, token_sha256=token_hash(token))
        return _user(records[0]) if records else None

    def revoke_token(self, name: str) -> User:
        """The user's token stops working at once, and every browser session of theirs ends."""
        with self._write.begin() as s:
            record = self._user_record(s, name)
            record.token_revoked_at = _now()
            s.execute(delete(SessionRecord).where(SessionRecord.user_id == record.id))
            s.flush()
            return _user(record)

    def new_token(self, name: str) -> NewUser:
        """A fresh token for an existing user (the old one, revoked or not, stops working)."""
        token = secrets.token_urlsafe(24)
        with self._write.begin() as s:
            record = self._user_record(s, name)
            record.token_sha256 = token_hash(token)
            record.token_revoked_at = None
            s.execute(delete(SessionRecord).where(SessionRecord.user_id == record.id))
            s.flush()
            return NewUser(user=_user(record), token=token)

    def _user_record(self, s: Session, name: str) -> UserRecord:
        record = s.scalars(select(UserRecord).where(UserRecord.name == name).with_for_update()).first()
        if record is None:
            raise NotFound(f"user {name!r} does not exist")
        return record

    # --------------------------------------------------------------------------------------------
    # Sessions (a browser's login; the cookie holds the session id, the table its hash)

    def create_session(self, user_id: int, max_seconds: float) -> str:
        """Start a session for a user who just proved their token; the id is returned once."""
        session_id = secrets.token_urlsafe(32)
        now = _now()
        with self._write.begin() as s:
            s.execute(delete(SessionRecord).where(SessionRecord.expires_at <= now))  # the table stays small
            s.add(SessionRecord(sid_sha256=token_hash(session_id), user_id=user_id, created_at=now,
                                last_seen_at=now, expires_at=now + timedelta(seconds=max_seconds)))
        return session_id

    def user_for_session(self, session_id: str, idle_seconds: float) -> User | None:
        """The user of a live session, else None (an expired one is removed); renews its idle clock.

        One read per request; the write that renews `last_seen_at` happens at most once a minute
        (more often only for an idle limit of minutes, so that activity always keeps a session alive).
        """
        if not session_id:
            return None
        records = self._rows(SESSION_USER, sid_sha256=token_hash(session_id))
        if not records:
            return None
        found, now = records[0], _now()
        if now >= found.expires_at or now - found.last_seen_at > timedelta(seconds=idle_seconds):
            self.end_session(session_id)
            return None
        if now - found.last_seen_at > min(SESSION_RENEW_EVERY, timedelta(seconds=idle_seconds / 4)):
            with self._write.begin() as s:
                s.execute(update(SessionRecord).where(SessionRecord.id == found.session_id).values(last_seen_at=now))
        return _user(found)

    def end_session(self, session_id: str) -> None:
        """Log out: the session id stops working at once (an unknown one is no error)."""
        with self._write.begin() as s:
            s.execute(delete(SessionRecord).where(SessionRecord.sid_sha256 == token_hash(session_id)))

    def count_sessions(self, user_id: int) -> int:
        """A user's live sessions, for the admin's list."""
        with self._read() as s:
            return s.scalar(select(func.count()).select_from(SessionRecord).where(
                SessionRecord.user_id == user_id, SessionRecord.expires_at > _now())) or 0

    # --------------------------------------------------------------------------------------------
    # Project membership (admins see every project; everyone else the ones they are a member of)

    def set_member(self, pid: int, name: str, role: Role) -> Member:
        """Make a user a member of a project with `role`, or change their role there."""
        with self._write.begin() as s:
            self._project_record(s, pid)
            user = self._user_record(s, name)
            record = s.scalars(select(MembershipRecord).where(MembershipRecord.project_id == pid,
                                                              MembershipRecord.user_id == user.id)).first()
            if record is None:
                s.add(MembershipRecord(project_id=pid, user_id=user.id, role=role.value))
            else:
                record.role = role.value
        return Member(project_id=pid, user=name, role=role)

    def remove_member(self, pid: int, name: str) -> None:
        """Take a user out of a project; NotFound if they were not in it."""
        with self._write.begin() as s:
            user = self._user_record(s, name)
            removed = s.execute(delete(MembershipRecord).where(MembershipRecord.project_id == pid,
                                                               MembershipRecord.user_id == user.id)).rowcount
        if not removed:
            raise NotFound(f"user {name!r} is not a member of project {pid}")

    def members(self, pid: int) -> list[Member]:
        """A project's members, by name."""
        with self._read() as s:
            self._project_record(s, pid)
            found = s.execute(select(UserRecord.name, MembershipRecord.role).join(
                MembershipRecord, MembershipRecord.user_id == UserRecord.id).where(
                MembershipRecord.project_id == pid).order_by(UserRecord.name)).all()
        return [Member(project_id=pid, user=name, role=Role(role)) for name, role in found]

    def project_role(self, user: User, pid: int) -> Role | None:
        """What `user` may do in project `pid`: admin everywhere, else their membership's role, else None.

        One read: every project-scoped request asks it.
        """
        if user.role == Role.admin:
            return Role.admin
        records = self._rows(MEMBER_ROLE, user_id=user.id, project_id=pid)
        return Role(records[0].role) if records else None

    def _visible_projects(self, s: Session, user: User | None) -> sa.Select | None:
        """The ids of the projects `user` is a member of (None: every project, for admins and the CLI)."""
        if user is None or user.role == Role.admin:
            return None
        return select(MembershipRecord.project_id).where(MembershipRecord.user_id == user.id)

    def list_users(self) -> list[User]:
        """Every user, oldest first, for the admin page."""
        with self._read() as s:
            return [_user(r) for r in s.scalars(select(UserRecord).order_by(UserRecord.id))]

    def count_users(self) -> int:
        """Whether a first start still has to create an admin."""
        with self._read() as s:
            return s.scalar(select(func.count()).select_from(UserRecord)) or 0

    # --------------------------------------------------------------------------------------------
    # Projects

    def create_project(self, data: ProjectCreate, creator: User | None = None) -> Project:
        """A new, empty project; names are unique so that people can tell projects apart.

        A creator who is not an admin becomes its reviewer, so that they can see what they made.
        """
        try:
            with self._write.begin() as s:
                record = ProjectRecord(name=data.name, description=data.description, created_at=_now())
                s.add(record)
                s.flush()
                if creator is not None and creator.role != Role.admin:
                    s.add(MembershipRecord(project_id=record.id, user_id=creator.id, role=Role.reviewer.value))
                return _project(record, {})
        except IntegrityError:
            raise Duplicate(f"name: project {data.name!r} already exists") from None

    def list_projects(self, visible_to: User | None = None) -> list[Project]:
        """The projects `visible_to` may see (all for an admin or None), with progress, oldest first."""
        with self._read() as s:
            return self._projects(s, None, self._visible_projects(s, visible_to))

    def project_id_named(self, name: str) -> int | None:
        """The id of the project of that (unique) name; None if there is none. One indexed lookup, no counts."""
        with self._read() as s:
            return s.scalar(select(ProjectRecord.id).where(ProjectRecord.name == name))

    def get_project(self, pid: int) -> Project:
        """One project with its progress; NotFound if there is none."""
        with self._read() as s:
            projects = self._projects(s, pid)
        if not projects:
            raise NotFound(f"project {pid} does not exist")
        return projects[0]

    def delete_project(self, pid: int) -> None:
        """Remove a project with everything in it; image files no other project uses are deleted too."""
        with self._write.begin() as s:
            self._project_record(s, pid)
            # Lock its jobs first, as apply_prelabel does (job, then image): no deadlock with a running job.
            s.execute(select(JobRecord.id).where(JobRecord.project_id == pid).with_for_update())
            images = select(ImageRecord.id).where(ImageRecord.project_id == pid)
            files = s.execute(select(ImageRecord.sha256, ImageRecord.extension)
                              .where(ImageRecord.project_id == pid)).all()
            s.execute(delete(RevisionRecord).where(RevisionRecord.image_id.in_(images)))
            s.execute(delete(PredictionRecord).where(PredictionRecord.image_id.in_(images)))
            s.execute(delete(ImageRecord).where(ImageRecord.project_id == pid))
            s.execute(delete(JobRecord).where(JobRecord.project_id == pid))
            s.execute(delete(ProjectRecord).where(ProjectRecord.id == pid))
        with self._read() as s:
            for sha256, extension in set(files):
                if s.scalar(select(func.count()).where(ImageRecord.sha256 == sha256)) == 0:
                    self.files.path(sha256, extension).unlink(missing_ok=True)

    def _projects(self, s: Session, pid: int | None, among: sa.Select | None = None) -> list[Project]:
        query = select(ProjectRecord).order_by(ProjectRecord.id)
        counts_query = select(ImageRecord.project_id, ImageRecord.status, func.count()).group_by(
            ImageRecord.project_id, ImageRecord.status)
        if among is not None:
            query = query.where(ProjectRecord.id.in_(among))
            counts_query = counts_query.where(ImageRecord.project_id.in_(among))
        if pid is not None:
            query = query.where(ProjectRecord.id == pid)
            counts_query = counts_query.where(ImageRecord.project_id == pid)
        counts: dict[int, dict[Status, int]] = {}
        for project_id, status, count in s.execute(counts_query):
            counts.setdefault(project_id, {})[Status(status)] = count
        return [_project(record, counts.get(record.id, {})) for record in s.scalars(query)]

    def _project_record(self, s: Session, pid: int) -> ProjectRecord:
        record = s.get(ProjectRecord, pid)
        if record is None:
            raise NotFound(f"project {pid} does not exist")
        return record

    # --------------------------------------------------------------------------------------------
    # Images

    def add_image(self, pid: int, filename: str, data: bytes, info: ImageInfo | None = None) -> Image:
        """Store an upload (ImageRejected if it is not a usable image); the same bytes twice are one image.

        `info` is `inspect_image(data)` when the caller has already checked these bytes (an upload of
        many files checks them all before storing any): the image is then not decoded twice.
        """
        with self._read() as s:
            self._project_record(s, pid)
        if info is None:
            info = inspect_image(data, self.max_bytes, self.max_pixels)
        path = self.files.put(data, info)  # a no-op when the file is there (from this or another project)
        existing = self._image_by_sha256(pid, info.sha256)
        if existing is not None:
            return existing
        try:
            with self._write.begin() as s:
                record = ImageRecord(project_id=pid, filename=filename, width=info.width, height=info.height,
                                     sha256=info.sha256, extension=info.extension, size_bytes=info.size_bytes,
                                     status=Status.unlabeled.value, version=0, created_at=_now())
                s.add(record)
                s.flush()
                image = _image(record, _now())
        except IntegrityError:  # the same bytes uploaded concurrently, or the project deleted meanwhile
            existing = self._image_by_sha256(pid, info.sha256)
            if existing is None:
                self.get_project(pid)
                raise
            return existing
        if not path.exists():  # a concurrent delete_project removed the file as an orphan: write it again
            self.files.put(data, info)
        return image

    def list_images(self, pid: int, status: Status | None = None, limit: int = 100, offset: int = 0) -> ImagePage:
        """One page of a project's images in upload order, optionally of one status, with the total."""
        with self._read() as s:
            self._project_record(s, pid)
            where = [ImageRecord.project_id == pid]
            if status is not None:
                where.append(ImageRecord.status == Status(status).value)
            total = s.scalar(select(func.count()).select_from(ImageRecord).where(*where)) or 0
            records = s.scalars(select(ImageRecord).where(*where).order_by(ImageRecord.id)
                                .limit(max(limit, 0)).offset(max(offset, 0)))
            now = _now()
            return ImagePage(total=total, items=[_image(r, now) for r in records])

    def get_image(self, iid: int) -> Image:
        """One image's metadata and status; NotFound if there is none.

        One read: every route of one image starts with it (a save needs the image's size to fit its
        rows), and through a session it would be a large share of a save's time in the store.
        """
        records = self._rows(IMAGE_BY_ID, id=iid)
        if not records:
            raise NotFound(f"image {iid} does not exist")
        return _image(records[0], _now())

    def image_file(self, iid: int) -> Path:
        """Where the image's bytes are, to serve them or to predict."""
        return self.image_files([iid])[iid]

    def image_files(self, iids: list[int]) -> dict[int, Path]:
        """Where each image's bytes are, in one read (a pre-label batch); NotFound if one is missing."""
        records = self._rows(FILES_OF_IMAGES, ids=iids)
        found = {r.id: self.files.path(r.sha256, r.extension) for r in records}
        for iid in iids:
            if iid not in found:
                raise NotFound(f"image {iid} does not exist")
        return found

    def next_image(self, pid: int, user: str, statuses: list[Status], hold_seconds: float = 600,
                   skip: int | None = None, rank_by: str | None = None) -> Image | None:
        """Hand `user` the next image to work on and hold it for them, so that no two labelers get the same one.

        The user's own unexpired hold comes first (a reload gives the same image back), then the lowest
        id that nobody holds or whose hold has expired. With `rank_by` (a model version), the image that
        model is least sure about comes first instead (its stored uncertainty, annotations.uncertainty;
        unscored images last), ties by id. `skip` gives that image back and moves on: the next free
        image after it in that order, wrapping around, never the skipped one. None when nothing is left.
        """
        if not statuses:
            return None
        with self._write.begin() as s:
            self._project_record(s, pid)
            now = _now()
            query = select(ImageRecord)
            ranking: list = []
            if rank_by is not None:
                uncertainty = func.coalesce(UncertaintyRecord.uncertainty, -1.0)
                query = query.outerjoin(UncertaintyRecord, and_(UncertaintyRecord.image_id == ImageRecord.id,
                                                                UncertaintyRecord.model_version == rank_by))
                ranking.append(uncertainty.desc())
            order = []
            if skip is not None:
                s.execute(update(ImageRecord).where(ImageRecord.id == skip, ImageRecord.held_by == user)
                          .values(held_by=None, held_until=None).execution_options(synchronize_session=False))
                if rank_by is None:
                    order.append(case((ImageRecord.id > skip, 0), else_=1))
                else:
                    skipped = s.scalar(select(UncertaintyRecord.uncertainty).where(
                        UncertaintyRecord.image_id == skip, UncertaintyRecord.model_version == rank_by))
                    skipped = -1.0 if skipped is None else skipped
                    after = or_(uncertainty < skipped, and_(uncertainty == skipped, ImageRecord.id > skip))
                    order.append(case((after, 0), else_=1))
            free = or_(ImageRecord.held_by.is_(None), ImageRecord.held_by == user,
                       ImageRecord.held_until.is_(None), ImageRecord.held_until <= now)
            mine_first = case((and_(ImageRecord.held_by == user, ImageRecord.held_until > now), 0), else_=1)
            # On PostgreSQL, SKIP LOCKED passes over an image another transaction is claiming right now;
            # on SQLite BEGIN IMMEDIATE already lets one claim run at a time.
            record = s.scalars(
                query
                .where(ImageRecord.project_id == pid, ImageRecord.status.in_([Status(x).value for x in statuses]),
                       free, ImageRecord.id != (skip if skip is not None else -1))
                .order_by(mine_first, *order, *ranking, ImageRecord.id).limit(1)
                .with_for_update(of=ImageRecord, skip_locked=True)
            ).first()
            if record is None:
                return None
            record.held_by = user
            record.held_until = now + timedelta(seconds=hold_seconds)
            s.flush()
            return _image(record, now)

    def hold_image(self, iid: int, user: str, hold_seconds: float = 600) -> Image:
        """Hold (or keep holding) an image for `user`: an editor open longer than a hold renews it.

        HeldByOther when someone else's hold has not expired: they are working on it.
        """
        with self._write.begin() as s:
            record = self._image_record(s, iid, lock=True)
            now = _now()
            if record.held_by not in (None, user) and record.held_until is not None and record.held_until > now:
                raise HeldByOther(f"image {iid} is held by {record.held_by} until "
                                  f"{record.held_until.isoformat(timespec='seconds')}")
            record.held_by = user
            record.held_until = now + timedelta(seconds=hold_seconds)
            s.flush()
            return _image(record, now)

    def release_hold(self, iid: int, user: str) -> None:
        """Give an image back before the hold expires (a hold of someone else is left alone)."""
        with self._write.begin() as s:
            self._image_record(s, iid)
            s.execute(update(ImageRecord).where(ImageRecord.id == iid, ImageRecord.held_by == user)
                      .values(held_by=None, held_until=None).execution_options(synchronize_session=False))

    def _image_record(self, s: Session, iid: int, lock: bool = False) -> ImageRecord:
        record = s.get(ImageRecord, iid, with_for_update=lock or None)
        if record is None:
            raise NotFound(f"image {iid} does not exist")
        return record

    def _image_by_sha256(self, pid: int, sha256: str) -> Image | None:
        with self._read() as s:
            record = s.scalars(select(ImageRecord).where(ImageRecord.project_id == pid,
                                                         ImageRecord.sha256 == sha256)).first()
            return None if record is None else _image(record, _now())

    # --------------------------------------------------------------------------------------------
    # Annotations

    def get_annotation(self, iid: int) -> Annotation:
        """The image's current annotation (version 0, unlabeled, no rows before the first save)."""
        with self._read() as s:
            return self._current_annotation(s, self._image_record(s, iid))

    def save_annotation(self, iid: int, base_version: int, rows: list[Row], status: Status, user: str | None,
                        comment: str | None = None, seconds_spent: float | None = None,
                        job_id: int | None = None, model_version: str | None = None, *,
                        role: Role | None = None, respect_holds: bool = False, take_over: bool = False,
                        hold_seconds: float = 600, pins: list[Pin] | None = None) -> Annotation:
        """Save a new revision on top of `base_version`, the version the client edited.

        VersionConflict (carrying what is stored now) if someone saved since: nothing is written then.
        `role` is the saver's: below reviewer, a reviewed image is refused (ReviewLocked). With
        `respect_holds`, another user's unexpired hold is refused (HeldByOther) unless `take_over`, which
        moves the hold to `user` for `hold_seconds`. The server's own writes (imports) pass neither.
        `pins` replace the reviewers' pins; None keeps those of `base_version`.
        """
        now = _now()
        with self._write.begin() as s:
            saved = self._compare_and_swap(s, iid, base_version, rows, Status(status), user, now, comment=comment,
                                           seconds_spent=seconds_spent, job_id=job_id, model_version=model_version,
                                           role=role, respect_holds=respect_holds, take_over=take_over,
                                           hold_seconds=hold_seconds, pins=pins)
        if saved is None:
            raise VersionConflict(self.get_annotation(iid))
        return saved

    def history(self, iid: int) -> list[Revision]:
        """Every saved revision, newest first: who changed what when (the rows are in get_revision)."""
        with self._read() as s:
            self._image_record(s, iid)
            records = s.scalars(select(RevisionRecord).where(RevisionRecord.image_id == iid)
                                .order_by(RevisionRecord.version.desc()))
            return [Revision(version=r.version, status=Status(r.status), row_count=r.row_count,
                             updated_by=r.updated_by, updated_at=r.updated_at, comment=r.comment,
                             seconds_spent=r.seconds_spent, job_id=r.job_id) for r in records]

    def get_revision(self, iid: int, version: int) -> Annotation:
        """An old revision in full, to look at or restore; NotFound for a version never saved."""
        with self._read() as s:
            self._image_record(s, iid)
            record = self._revision_record(s, iid, version)
            if record is None:
                raise NotFound(f"image {iid} has no version {version}")
            return _annotation(record)

    def model_changes(self, pid: int, unsaved_predictions: Sequence[tuple[int, PredictResponse]] = ()
                      ) -> list[ModelChanges]:
        """Per model version, how much people changed its rows on the project's submitted and reviewed images.

        Read from what the store keeps anyway: every revision with its rows, the cached predictions (and
        `unsaved_predictions`, (image id, prediction) the model has answered but not yet cached), and each
        image's active seconds while it was with its labelers.
        """
        with self._read() as s:
            project = self._project_record(s, pid)
            threshold = DEFAULT_THRESHOLD if project.prelabel_threshold is None else project.prelabel_threshold
            labeled_statuses = [Status.submitted.value, Status.reviewed.value]
            images = dict(s.execute(select(ImageRecord.id, ImageRecord.active_seconds).where(
                ImageRecord.project_id == pid, ImageRecord.status.in_(labeled_statuses))).all())
            revisions = defaultdict(list)
            for revision in s.scalars(select(RevisionRecord).where(RevisionRecord.image_id.in_(list(images)))
                                      .order_by(RevisionRecord.version)):
                revisions[revision.image_id].append(revision)
            predictions = defaultdict(list)
            for iid, prediction in unsaved_predictions:
                if iid in images:
                    predictions[iid].append(prediction)
            for record in s.scalars(select(PredictionRecord).where(PredictionRecord.image_id.in_(list(images)))
                                    .order_by(PredictionRecord.created_at.desc())):
                predictions[record.image_id].append(_prediction(record))
        per_image = []
        for iid, active_seconds in images.items():
            history = revisions[iid]
            labeled = [Row.model_validate(row) for row in history[-1].rows] if history else []
            by_job = [r for r in history if r.job_id is not None and r.model_version is not None]
            if by_job:
                offer = job_offer(by_job[-1].model_version, [Row.model_validate(row) for row in by_job[-1].rows])
            else:
                offer = best_offer(labeled, [prediction_offer(p) for p in predictions[iid]])
            per_image.append(image_changes(labeled, offer, threshold, active_seconds))
        return summarize(per_image)

    def _current_annotation(self, s: Session, image: ImageRecord) -> Annotation:
        if image.version == 0:
            return Annotation(image_id=image.id, version=0, status=Status(image.status), rows=[])
        return _annotation(self._revision_record(s, image.id, image.version))

    def _revision_record(self, s: Session, iid: int, version: int) -> RevisionRecord | None:
        return s.scalars(select(RevisionRecord).where(RevisionRecord.image_id == iid,
                                                      RevisionRecord.version == version)).first()

    def _compare_and_swap(self, s: Session, iid: int, base_version: int, rows: list[Row], status: Status,
                          user: str | None, now: datetime, comment: str | None, seconds_spent: float | None,
                          job_id: int | None, model_version: str | None, role: Role | None = None,
                          respect_holds: bool = False, take_over: bool = False,
                          hold_seconds: float = 600, pins: list[Pin] | None = None) -> Annotation | None:
        """Bump the image's version from `base_version` and insert that revision; None if the version moved.

        The UPDATE's WHERE is the check (version, review lock, holds): on PostgreSQL a concurrent save,
        review or hold waits for this transaction's row lock, or this one for theirs, and the WHERE is then
        evaluated on the row as they left it; on SQLite writers run one at a time. ReviewLocked or
        HeldByOther when that is why nothing matched, NotFound for an image that is not there.
        Core statements on the session's connection, not the ORM's unit of work: the ORM's flush of one
        new revision costs more than the fit of its rows.
        """
        connection = s.connection()
        params = {"image_id": iid, "base": base_version, "new_status": status.value, "user": user, "now": now,
                  "may_change_reviewed": may_change_reviewed(role), "ignore_holds": take_over or not respect_holds,
                  "seconds": seconds_spent or 0.0}
        if status in RELEASING_STATUSES:
            bump = BUMP_VERSION_AND_RELEASE
        elif take_over:
            # only this statement names the bind: a key matching a column would be SET by the others
            bump, params["held_until"] = BUMP_VERSION_AND_HOLD, now + timedelta(seconds=hold_seconds)
        else:
            bump = BUMP_VERSION
        if connection.execute(bump, params).rowcount != 1:
            # Locked from here to the commit: the reason read now is the reason, and a retry is final.
            image = self._image_record(s, iid, lock=True)
            if image.version != base_version:
                return None
            if Status(image.status) == Status.reviewed and not may_change_reviewed(role):
                raise ReviewLocked(f"status: image {iid} is reviewed; only a reviewer or an admin may change it "
                                   f"({user} is a {role})")
            held = image.held_by not in (None, user) and image.held_until is not None and image.held_until > now
            if held and not params["ignore_holds"]:
                raise HeldByOther(f"take_over: {image.held_by} holds image {iid} until "
                                  f"{image.held_until.isoformat(timespec='seconds')} and may be working on it; "
                                  f"send take_over to save anyway (the hold then passes to {user})")
            # the check that failed no longer holds (its cause committed between the bump and the read)
            if connection.execute(bump, params).rowcount != 1:
                return None
        version = base_version + 1
        if pins is None:
            kept = connection.execute(BASE_PINS, {"image_id": iid, "base": base_version}).scalar()
            pins = [Pin.model_validate(pin) for pin in kept or []]
        connection.execute(INSERT_REVISION, {
            "image_id": iid, "version": version, "status": status.value, "row_count": len(rows),
            "rows": [row.model_dump(mode="json") for row in rows], "updated_by": user, "updated_at": now,
            "comment": comment, "seconds_spent": seconds_spent, "job_id": job_id, "model_version": model_version,
            "pins": [pin.model_dump(mode="json") for pin in pins] or None})
        return Annotation(image_id=iid, version=version, status=status, rows=rows, updated_by=user, updated_at=now,
                          comment=comment, seconds_spent=seconds_spent, model_version=model_version, pins=pins)

    # --------------------------------------------------------------------------------------------
    # Predictions (a cache: one per image and model version)

    def get_prediction(self, iid: int, model_version: str) -> PredictResponse | None:
        """The model's earlier answer for this image, so that it is not computed twice."""
        return self.get_predictions([iid], model_version).get(iid)

    def get_predictions(self, iids: list[int], model_version: str) -> dict[int, PredictResponse]:
        """The cached predictions among these images (one query for a pre-label batch)."""
        records = self._rows(PREDICTIONS_OF_IMAGES, ids=iids, model_version=model_version)
        return {r.image_id: _prediction(r) for r in records}

    def all_predictions(self, iid: int) -> list[PredictResponse]:
        """Every cached prediction of an image, of any model version: what a save's model rows may claim to be."""
        with self._read() as s:
            return [_prediction(r) for r in s.scalars(select(PredictionRecord).where(PredictionRecord.image_id == iid))]

    def prediction_or_file(self, iid: int, model_version: str) -> tuple[PredictResponse | None, Path]:
        """An image's cached prediction (None if there is none yet) and its file, in one query.

        What "predict" needs before it may run the model; NotFound if there is no such image.
        One read, made before every predict.
        """
        records = self._rows(PREDICTION_OR_FILE, id=iid, model_version=model_version)
        if not records:
            raise NotFound(f"image {iid} does not exist")
        found = records[0]
        cached = None if found.prediction_id is None else _prediction(found)
        return cached, self.files.path(found.sha256, found.extension)

    def put_prediction(self, iid: int, prediction: PredictResponse) -> None:
        """Cache a prediction (replacing the one of the same model version); NotFound if there is no such image."""
        if not self.put_predictions([(iid, prediction)]):
            raise NotFound(f"image {iid} does not exist")

    def put_predictions(self, items: list[tuple[int, PredictResponse]]) -> int:
        """Cache many predictions in one transaction and one statement; how many were written.

        An image deleted since it was predicted is passed over: a cache write that loses that race is
        not an error, and it must not cost the other images their entries.
        """
        now = _now()
        with self._write.begin() as s:
            existing = set(s.scalars(select(ImageRecord.id).where(ImageRecord.id.in_([iid for iid, _ in items]))))
            values = [{"image_id": iid, "model_version": prediction.model_version, "elapsed_ms": prediction.elapsed_ms,
                       "created_at": now, "rows": [row.model_dump(mode="json") for row in prediction.rows]}
                      for iid, prediction in items if iid in existing]
            self.upsert_per_model_version(s, PredictionRecord.__table__, values)
        return len(values)

    def upsert_per_model_version(self, session: Session, table, values: list[dict]) -> None:
        """Write rows keyed by (image_id, model_version) in one statement, replacing the other columns of
        a row already there: what a model computed about an image, cached per model version."""
        if not values:
            return
        insert = sqlite.insert if self.kind == "sqlite" else postgresql.insert
        statement = insert(table)
        keys = ("image_id", "model_version")
        statement = statement.on_conflict_do_update(
            index_elements=list(keys), set_={name: statement.excluded[name] for name in values[0] if name not in keys})
        session.execute(statement, values)

    # --------------------------------------------------------------------------------------------
    # Jobs (their state; the thread that runs them is the server's)

    def create_job(self, pid: int, params: PrelabelRequest, created_by: str | None,
                   model_version: str | None) -> Job:
        """Queue a pre-label job over the project's images as they are now; JobBusy if one is active.

        A partial unique index (one queued/running job per project) decides between concurrent callers.
        The job's threshold becomes the project's, in the same transaction: a job that is refused changes none.
        """
        statuses = [s.value for s in prelabel_statuses(params)]
        for _ in range(3):
            try:
                with self._write.begin() as s:
                    project = self._project_record(s, pid)
                    active = self._active_job(s, pid)
                    if active is not None:
                        raise JobBusy(_job(active))
                    in_project = ImageRecord.project_id == pid
                    last_image_id = s.scalar(select(func.max(ImageRecord.id)).where(in_project)) or 0
                    total = s.scalar(select(func.count()).select_from(ImageRecord)
                                     .where(in_project, ImageRecord.status.in_(statuses))) or 0
                    now = _now()
                    record = JobRecord(kind="prelabel", project_id=pid, status=JobStatus.queued.value, done=0,
                                       total=total, errors=0, skipped=0, error_messages=[],
                                       params=params.model_dump(mode="json"),
                                       model_version=model_version, created_by=created_by, cursor_image_id=0,
                                       last_image_id=last_image_id, created_at=now, updated_at=now)
                    s.add(record)
                    project.prelabel_threshold = params.threshold
                    s.flush()
                    return _job(record)
            except IntegrityError:  # another caller's job got in first (or the project was deleted)
                with self._read() as s:
                    self._project_record(s, pid)
                    active = self._active_job(s, pid)
                    if active is not None:
                        raise JobBusy(_job(active)) from None
        raise StoreError(f"project {pid}: could not queue a job (the active job kept changing)")

    def get_job(self, jid: int) -> Job:
        """A job's progress; NotFound if there is none. A progress bar polls it."""
        return _job(self._job_row(jid))

    def _job_row(self, jid: int) -> sa.Row:
        records = self._rows(JOB_BY_ID, id=jid)
        if not records:
            raise NotFound(f"job {jid} does not exist")
        return records[0]

    def list_jobs(self, pid: int) -> list[Job]:
        """A project's jobs, newest first (the queue page shows the running one's progress)."""
        with self._read() as s:
            self._project_record(s, pid)
            return [_job(r) for r in s.scalars(select(JobRecord).where(JobRecord.project_id == pid)
                                               .order_by(JobRecord.id.desc()))]

    def active_jobs(self) -> list[Job]:
        """The queued and running jobs, oldest first: what a starting server resumes."""
        with self._read() as s:
            records = s.scalars(select(JobRecord).where(JobRecord.status.in_(ACTIVE_JOB_STATUSES))
                                .order_by(JobRecord.id))
            return [_job(r) for r in records]

    def active_job_ids(self) -> list[int]:
        """The ids of the queued and running jobs, oldest first: what a starting server resumes.

        Ids only: a job record this version cannot read must fail that one job, not the server's start.
        """
        with self._read() as s:
            return list(s.scalars(select(JobRecord.id).where(JobRecord.status.in_(ACTIVE_JOB_STATUSES))
                                  .order_by(JobRecord.id)))

    def set_job_status(self, jid: int, status: JobStatus, message: str | None = None,
                       lease_owner: str | None = None) -> Job:
        """Move an active job on (running, done, failed); a finished job is left as it is.

        So a runner that finishes just after a cancel cannot turn "cancelled" into "done". A job that ends
        done accounts for its whole total: the images it counted but never reached were passed over by
        `prelabel_candidates` because people saved them since, and are counted as skipped. With
        `lease_owner`, only that process's lease may move it (one that lost its lease changes nothing).
        """
        with self._write.begin() as s:
            record = self._job_record(s, jid, lock=True)
            if JobStatus(record.status).active and lease_owner in (None, record.lease_owner):
                if status == JobStatus.done and record.done < record.total:
                    record.skipped += record.total - record.done
                    record.done = record.total
                record.status = JobStatus(status).value
                if message:
                    record.error_messages = [*record.error_messages, message][-MAX_JOB_MESSAGES:]
                record.updated_at = _now()
                s.flush()
            return _job(record)

    def cancel_job(self, jid: int) -> Job:
        """Stop a queued or running job after the image in hand; a finished job is returned unchanged."""
        return self.set_job_status(jid, JobStatus.cancelled)

    def prelabel_candidates(self, jid: int, limit: int, after: int | None = None) -> list[Image]:
        """The job's next images: after its cursor, up to the newest image it was created with, by id.

        Status is checked now, so an image someone labeled since the job was queued is passed over.
        `after` skips further ahead than the stored cursor: a runner that predicts the next batch while
        the last one is still being written asks for the images after that one. The runner makes
        these reads while the model predicts the batch before.
        """
        job = self._job_row(jid)
        if not JobStatus(job.status).active:
            return []
        statuses = [x.value for x in prelabel_statuses(PrelabelRequest.model_validate(job.params))]
        records = self._rows(JOB_CANDIDATES, project_id=job.project_id, statuses=statuses, limit=max(limit, 0),
                                   after=max(job.cursor_image_id, after or 0), last=job.last_image_id)
        now = _now()
        return [_image(r, now) for r in records]

    def apply_prelabel(self, jid: int, iid: int, model_rows: list[Row], model_version: str) -> bool:
        """Write one image's pre-label and advance the job past it, in one transaction; whether rows were written.

        The image is re-read here: if a person saved it since it was picked (and the job may not touch
        human work) it is left alone. Human and edited rows are kept as they are; the model's rows are
        replaced. An image at or before the cursor (already handled) or a job no longer active is a no-op.
        """
        return self.apply_prelabels(jid, [(iid, model_rows)], model_version)[0]

    def apply_prelabels(self, jid: int, items: list[tuple[int, list[Row]]], model_version: str,
                        lease_owner: str | None = None) -> list[bool]:
        """`apply_prelabel` for a batch of (image id, model rows), ascending ids, in ONE transaction.

        One commit, one read of the images and their current revisions, one UPDATE and one INSERT
        statement per batch instead of per image: the job keeps up with the predictor, and the
        cursor still moves exactly as far as the rows that were committed. With `lease_owner`, a process
        whose lease another has taken over (annotations.leases) writes nothing.
        """
        now = _now()
        with self._write.begin() as s:
            job = self._job_record(s, jid, lock=True)  # job first, then images: the order delete_project uses
            if not JobStatus(job.status).active or lease_owner not in (None, job.lease_owner):
                return [False] * len(items)
            todo = [(iid, rows) for iid, rows in items if iid > job.cursor_image_id]
            ids = [iid for iid, _ in todo]
            images = {r.id: r for r in s.scalars(select(ImageRecord).where(ImageRecord.id.in_(ids))
                                                 .order_by(ImageRecord.id).with_for_update())}
            for iid in ids:
                if iid not in images:
                    raise NotFound(f"image {iid} does not exist")
                if images[iid].project_id != job.project_id:
                    raise NotFound(f"image {iid} is not in project {job.project_id} of job {jid}")
            allowed = prelabel_statuses(PrelabelRequest.model_validate(job.params))
            eligible = [iid for iid in ids if Status(images[iid].status) in allowed]
            current = self._current_annotations(s, [images[iid] for iid in eligible])
            updates, revisions = [], []
            for iid, model_rows in todo:
                if iid not in current:
                    continue
                annotation = current[iid]
                rows = merge_model_rows(annotation.rows, model_rows)
                status = annotation.status
                if status in (Status.unlabeled, Status.prelabeled) and all(r.source == RowSource.model for r in rows):
                    status = Status.prelabeled
                if annotation.version != 0 and rows == annotation.rows and status == annotation.status:
                    continue
                image = images[iid]
                release = status in RELEASING_STATUSES
                updates.append({"b_id": iid, "b_version": annotation.version, "new_version": annotation.version + 1,
                                "new_status": status.value, "new_held_by": None if release else image.held_by,
                                "new_held_until": None if release else image.held_until})
                revisions.append({"image_id": iid, "version": annotation.version + 1, "status": status.value,
                                  "rows": [row.model_dump(mode="json") for row in rows], "row_count": len(rows),
                                  "updated_by": f"model:{model_version}", "updated_at": now, "comment": None,
                                  "seconds_spent": None, "job_id": jid, "model_version": model_version,
                                  "pins": [pin.model_dump(mode="json") for pin in annotation.pins] or None})
            if updates:  # the images are locked (or, on SQLite, this is the only writer): versions cannot move
                connection = s.connection()
                table = ImageRecord.__table__
                connection.execute(table.update()
                                   .where(table.c.id == bindparam("b_id"), table.c.version == bindparam("b_version"))
                                   .values(version=bindparam("new_version"), status=bindparam("new_status"),
                                           held_by=bindparam("new_held_by"), held_until=bindparam("new_held_until")),
                                   updates)
                connection.execute(RevisionRecord.__table__.insert(), revisions)
            if todo:
                job.cursor_image_id = todo[-1][0]
                job.done += len(todo)
                job.skipped += len(ids) - len(eligible)  # a person saved them since they were picked
                job.updated_at = now
        written = {u["b_id"] for u in updates}
        return [iid in written for iid, _ in items]

    def _current_annotations(self, s: Session, images: list[ImageRecord]) -> dict[int, Annotation]:
        """The current annotation of each image, with one query for all those that have one."""
        out = {r.id: Annotation(image_id=r.id, version=0, status=Status(r.status), rows=[])
               for r in images if r.version == 0}
        versioned = [(r.id, r.version) for r in images if r.version != 0]
        if versioned:
            for record in s.scalars(select(RevisionRecord).where(
                    tuple_(RevisionRecord.image_id, RevisionRecord.version).in_(versioned))):
                out[record.image_id] = _annotation(record)
        return out

    def fail_prelabel(self, jid: int, iid: int, reason: str, lease_owner: str | None = None) -> Job:
        """Record that one image could not be pre-labeled, and go on past it (as `apply_prelabels`, fenced
        by `lease_owner` when given)."""
        with self._write.begin() as s:
            job = self._job_record(s, jid, lock=True)
            if JobStatus(job.status).active and iid > job.cursor_image_id and lease_owner in (None, job.lease_owner):
                job.cursor_image_id = iid
                job.done += 1
                job.errors += 1
                job.error_messages = [*job.error_messages, f"image {iid}: {reason}"][-MAX_JOB_MESSAGES:]
                job.updated_at = _now()
                s.flush()
            return _job(job)

    def job_leases(self, owner: str, seconds: float) -> Leases:
        """The pre-label jobs' leases as process `owner` takes them (annotations.leases)."""
        return Leases(JobRecord, self._write, owner, seconds, exclusive=self.engine.dialect.name == "sqlite")

    def _job_record(self, s: Session, jid: int, lock: bool = False) -> JobRecord:
        record = s.get(JobRecord, jid, with_for_update=lock or None)
        if record is None:
            raise NotFound(f"job {jid} does not exist")
        return record

    def _active_job(self, s: Session, pid: int) -> JobRecord | None:
        return s.scalars(select(JobRecord).where(JobRecord.project_id == pid,
                                                 JobRecord.status.in_(ACTIVE_JOB_STATUSES))).first()


# ------------------------------------------------------------------------------------------------
# Records to schemas


def _prediction(record: PredictionRecord | sa.Row) -> PredictResponse:
    return PredictResponse(model_version=record.model_version, elapsed_ms=record.elapsed_ms, cached=True,
                           rows=[PredictedRow.model_validate(row) for row in record.rows])


def _user(record: UserRecord | sa.Row) -> User:
    return User(id=record.id, name=record.name, role=Role(record.role), created_at=record.created_at,
                token_revoked_at=record.token_revoked_at)


def _project(record: ProjectRecord, counts: dict[Status, int]) -> Project:
    counts = {status: counts.get(status, 0) for status in Status}
    threshold = DEFAULT_THRESHOLD if record.prelabel_threshold is None else record.prelabel_threshold
    return Project(id=record.id, name=record.name, description=record.description, created_at=record.created_at,
                   image_count=sum(counts.values()), counts=counts, threshold=threshold,
                   model_version=record.model_version)


def _image(record: ImageRecord | sa.Row, now: datetime) -> Image:
    held = record.held_by is not None and record.held_until is not None and record.held_until > now
    return Image(id=record.id, project_id=record.project_id, filename=record.filename, width=record.width,
                 height=record.height, sha256=record.sha256, size_bytes=record.size_bytes,
                 status=Status(record.status), version=record.version, created_at=record.created_at,
                 held_by=record.held_by if held else None, submitted_by=record.submitted_by,
                 active_seconds=record.active_seconds)


def _annotation(record: RevisionRecord) -> Annotation:
    return Annotation(image_id=record.image_id, version=record.version, status=Status(record.status),
                      rows=[Row.model_validate(row) for row in record.rows], updated_by=record.updated_by,
                      updated_at=record.updated_at, comment=record.comment, seconds_spent=record.seconds_spent,
                      model_version=record.model_version, pins=[Pin.model_validate(pin) for pin in record.pins or []])


def _job(record: JobRecord | sa.Row) -> Job:
    return Job(id=record.id, kind=record.kind, project_id=record.project_id, status=JobStatus(record.status),
               done=record.done, total=record.total, errors=record.errors, skipped=record.skipped,
               error_messages=list(record.error_messages or []), params=PrelabelRequest.model_validate(record.params),
               model_version=record.model_version, created_by=record.created_by, runner=record.lease_owner,
               created_at=record.created_at, updated_at=record.updated_at)
