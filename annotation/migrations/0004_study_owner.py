"""Per-study ownership: ``Study.owner``.

Existing studies get their creator (``created_by``) as owner, so an admin
keeps the studies they made. Studies without a recorded creator (the demo
study, studies made from the command line) stay without an owner: only
superusers manage those until one assigns an owner (Django admin).
"""

import django.db.models.deletion
from django.conf import settings
from django.db import migrations, models


def owners_from_creators(apps, schema_editor):
    Study = apps.get_model("annotation", "Study")
    for study in Study.objects.filter(owner__isnull=True, created_by__isnull=False):
        study.owner_id = study.created_by_id
        study.save(update_fields=["owner"])


class Migration(migrations.Migration):
    dependencies = [
        ("annotation", "0003_study_pair_selection"),
        migrations.swappable_dependency(settings.AUTH_USER_MODEL),
    ]

    operations = [
        migrations.AddField(
            model_name="study",
            name="owner",
            field=models.ForeignKey(
                blank=True,
                null=True,
                on_delete=django.db.models.deletion.SET_NULL,
                related_name="studies_owned",
                to=settings.AUTH_USER_MODEL,
            ),
        ),
        migrations.RunPython(owners_from_creators, migrations.RunPython.noop),
    ]
