"""The forms of the annotation pages: studies, label quality, jobs,
questionnaires and evaluation runs."""

from __future__ import annotations

import copy

from django import forms

from learning.evaluation.algorithms import ALGORITHM_NAMES
from learning.labels.aggregation import AGGREGATIONS

from . import selectors, services
from .models import BehaviourDataset, Job, ModelArtifact, Respondent, Study


def _seed_field() -> forms.IntegerField:
    """The seed of a study's pair sampling or of a job's draws."""
    return forms.IntegerField(min_value=0, max_value=2**31 - 1, initial=0)


def _percent_field(
    label: str, *, initial: float, max_value: float = 100, help_text: str = ""
) -> forms.FloatField:
    """A share in percent, from 0 to ``max_value``."""
    return forms.FloatField(
        min_value=0,
        max_value=max_value,
        initial=initial,
        label=label,
        help_text=help_text,
    )


# --- studies and label quality --------------------------------------------


def _usable_datasets():
    """Datasets a study can sample pairs from: merged steps, not failed."""
    return BehaviourDataset.objects.filter(
        status__in=[BehaviourDataset.Status.READY, BehaviourDataset.Status.GENERATING],
        steps_merged__gt=0,
    ).order_by("env", "name")


class StudyForm(forms.Form):
    """A new study. The attribute fields are those of one environment."""

    name = forms.CharField(max_length=120)
    dataset = forms.ModelChoiceField(queryset=BehaviourDataset.objects.none())
    segment_length = forms.IntegerField(
        min_value=10,
        max_value=1000,
        initial=100,
        help_text="steps per clip; 100 steps is about 3 s at 30 fps",
    )
    pair_selection = forms.ChoiceField(
        choices=Study.PairSelection.choices,
        initial=Study.PairSelection.UNIFORM,
        help_text="active: once an attribute model exists, new pairs are those its "
        "ensemble disagrees on most",
    )
    n_pairs = forms.IntegerField(
        min_value=1, max_value=100_000, initial=200, label="Number of pairs"
    )
    labels_per_worker = forms.IntegerField(
        min_value=1, max_value=10_000, initial=120, label="Label sets per worker"
    )
    overlap_percent = _percent_field(
        "Overlap pairs (%)",
        initial=10,
        help_text="pairs labelled by three workers, for inter-annotator agreement",
    )
    gold_percent = _percent_field(
        "Gold rate (%)",
        initial=5,
        max_value=50,
        help_text="share of each worker's pairs that are obvious control pairs",
    )
    assignment_expiry_minutes = forms.IntegerField(
        min_value=1,
        max_value=24 * 60,
        initial=30,
        label="Assignment expiry (minutes)",
        help_text="an unanswered pair goes back to the pool after this long",
    )
    completion_redirect_url = forms.URLField(
        required=False,
        label="Completion redirect URL",
        assume_scheme="https",
        help_text="where finished workers go, e.g. the platform's completion URL",
    )
    seed = _seed_field()

    def __init__(self, *args, env: str, **kwargs):
        super().__init__(*args, **kwargs)
        self.env = env
        self.fields["dataset"].queryset = _usable_datasets().filter(env=env)
        self.attribute_names = []
        self.attribute_labels = {}
        for attribute in services.default_attributes(env):
            name = attribute["name"]
            self.attribute_names.append(name)
            self.attribute_labels[name] = attribute["label"]
            self.fields[f"use_{name}"] = forms.BooleanField(
                required=False, initial=True, label=attribute["label"]
            )
            self.fields[f"definition_{name}"] = forms.CharField(
                required=False,
                max_length=1000,
                initial=attribute["definition"],
                widget=forms.Textarea(attrs={"rows": 2}),
                label=f"{attribute['label']} definition",
            )

    def study_fields(self):
        """The bound fields that are not per-attribute, for the template."""
        return [
            self[name]
            for name in self.fields
            if not name.startswith(("use_", "definition_"))
        ]

    def attribute_rows(self):
        """(checkbox, definition) bound fields per attribute, for the template."""
        return [
            (self[f"use_{name}"], self[f"definition_{name}"])
            for name in self.attribute_names
        ]

    def clean(self):
        data = super().clean()
        chosen = []
        for name in self.attribute_names:
            if not data.get(f"use_{name}"):
                continue
            definition = (data.get(f"definition_{name}") or "").strip()
            if not definition:
                self.add_error(
                    f"definition_{name}",
                    f"{self.attribute_labels[name]} is chosen: give its definition",
                )
            chosen.append(
                {
                    "name": name,
                    "label": self.attribute_labels[name],
                    "definition": definition,
                }
            )
        if not chosen:
            raise forms.ValidationError("Choose at least one attribute.")
        data["attributes"] = chosen
        dataset, length = data.get("dataset"), data.get("segment_length")
        if (
            dataset is not None
            and length is not None
            and dataset.steps_merged < 2 * length
        ):
            self.add_error(
                "segment_length",
                f"dataset {dataset.name} has {dataset.steps_merged} steps so far; "
                f"two {length}-step segments need at least {2 * length}",
            )
        return data


class ExcludeBelowForm(forms.Form):
    min_gold_accuracy_percent = _percent_field("Gold accuracy below (%)", initial=60)
    min_gold_labels = forms.IntegerField(
        min_value=1,
        max_value=10_000,
        initial=services.MIN_GOLD_LABELS,
        label="among workers with at least this many gold labels",
    )


class WorkerExclusionForm(forms.Form):
    excluded = forms.TypedChoiceField(
        choices=[("1", "exclude"), ("0", "include")], coerce=lambda v: v == "1"
    )
    reason = forms.CharField(required=False, max_length=200)


class InvitationForm(forms.Form):
    max_uses = forms.IntegerField(min_value=1, max_value=1_000_000, initial=1000)
    days = forms.IntegerField(
        min_value=1,
        max_value=services.INVITATION_MAX_DAYS,
        initial=services.INVITATION_DAYS,
        required=False,
    )
    back = forms.ChoiceField(
        choices=[("detail", "detail"), ("quality", "quality")], required=False
    )


# --- jobs -----------------------------------------------------------------


ASM_PRESETS = ("cpu-demo", "paper")


class TrainASMForm(forms.Form):
    source = forms.ChoiceField(
        choices=[
            ("study", "This study's labels"),
            ("synthetic", "Synthetic labels (scripts)"),
            ("imported", "Imported feedback file"),
        ],
        initial="study",
    )
    feedback = forms.ChoiceField(
        choices=[("", "—")],
        required=False,
        help_text="the imported feedback file (imported source only)",
    )
    exclude_flagged = forms.BooleanField(
        required=False, initial=True, label="Leave out excluded workers"
    )
    aggregation = forms.ChoiceField(
        choices=list(AGGREGATIONS.items()),
        initial="all",
        required=False,
        label="Overlapping labels",
        help_text="how a pair labelled by several workers enters training",
    )
    preset = forms.ChoiceField(
        choices=[(p, p) for p in ASM_PRESETS], initial="cpu-demo"
    )
    synthetic_labels = forms.IntegerField(
        min_value=100,
        max_value=100_000,
        initial=3200,
        required=False,
        help_text="number of synthetic training labels (synthetic source only)",
    )
    steps = forms.IntegerField(
        min_value=10,
        max_value=100_000,
        required=False,
        help_text="gradient steps; empty for the preset's",
    )
    seed = _seed_field()

    def __init__(self, *args, study: Study | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        if study is not None:
            self.fields["feedback"].choices = [("", "—")] + [
                (item.name, f"{item.name} ({item.pairs} pairs)")
                for item in selectors.imported_feedback_list(dataset=study.dataset)
            ]

    def clean(self):
        cleaned = super().clean()
        if cleaned.get("source") == "imported" and not cleaned.get("feedback"):
            self.add_error("feedback", "choose an imported feedback file")
        return cleaned


class ImportFeedbackForm(forms.Form):
    file = forms.FileField(help_text="feedback HDF5 (pref, obs1, obs2)")
    attributes = forms.CharField(
        required=False,
        max_length=400,
        help_text="pref's columns in order, comma-separated (when the file names none)",
    )
    name = forms.SlugField(max_length=80, help_text="stored under this name")


class RelabelForm(forms.Form):
    model = forms.ModelChoiceField(queryset=ModelArtifact.objects.none())

    def __init__(self, *args, study: Study, user, **kwargs):
        super().__init__(*args, **kwargs)
        # Only models of studies this admin manages: another admin's model
        # is refused like one that does not exist.
        self.fields["model"].queryset = selectors.model_artifacts_usable_by(
            user=user
        ).filter(kind=ModelArtifact.Kind.ASM, env=study.env)


# --- questionnaires -------------------------------------------------------


VIDEO_SIZES = {"160x120": (160, 120), "320x240": (320, 240), "480x360": (480, 360)}


def _attribute_choices() -> list[tuple[str, str]]:
    from learning.data.attributes import ATTRIBUTES

    envs: dict[str, list[str]] = {}
    for env, attributes in ATTRIBUTES.items():
        for attribute in attributes:
            envs.setdefault(attribute.name, []).append(env)
    return [(name, f"{name} ({', '.join(e)})") for name, e in envs.items()]


class BuildForm(forms.Form):
    name = forms.CharField(max_length=120, initial="Sorting questionnaire")
    planners = forms.ModelMultipleChoiceField(
        queryset=ModelArtifact.objects.none(),
        widget=forms.CheckboxSelectMultiple,
        help_text="each planner's evaluation run also gives its baselines",
    )
    algorithms = forms.MultipleChoiceField(
        choices=[(a, a) for a in ALGORITHM_NAMES],
        initial=list(ALGORITHM_NAMES),
        widget=forms.CheckboxSelectMultiple,
    )
    attributes = forms.MultipleChoiceField(
        choices=_attribute_choices,
        widget=forms.CheckboxSelectMultiple,
        help_text="only attributes a planner learnt are rendered for it",
    )
    sets_per_cell = forms.IntegerField(
        min_value=1,
        max_value=services.questionnaires.MAX_SETS_PER_CELL,
        initial=3,
        label="Video sets per condition",
        help_text="a condition is one planner, algorithm and attribute",
    )
    sets_per_evaluator = forms.IntegerField(
        min_value=1, max_value=10_000, initial=6, label="Video sets per evaluator"
    )
    seconds = forms.FloatField(
        min_value=0.5,
        max_value=30,
        initial=5,
        label="Seconds per video",
        help_text="the paper: 5 s of motion after the change",
    )
    before_seconds = forms.FloatField(
        min_value=0,
        max_value=10,
        required=False,
        label="Seconds before the change",
        help_text="blank: the paper's 3 s for Walker, none elsewhere",
    )
    video_size = forms.ChoiceField(
        choices=[(k, k) for k in VIDEO_SIZES], initial="320x240"
    )
    seed = _seed_field()
    completion_redirect_url = forms.URLField(
        required=False,
        assume_scheme="https",
        label="Completion redirect URL",
        help_text="where finished evaluators go, e.g. the platform's completion URL",
    )

    def __init__(self, *args, user, **kwargs):
        super().__init__(*args, **kwargs)
        planners = selectors.model_artifacts_usable_by(user=user).filter(
            kind=ModelArtifact.Kind.PLANNER
        )
        self.fields["planners"].queryset = planners
        latest = planners.order_by("-created_at").first()
        if latest is not None and not self.is_bound:
            self.initial["planners"] = [latest.pk]
            # What its run trained: a run of AlignDiff alone has no baselines.
            self.initial["algorithms"] = services.planner_algorithms(planner=latest)
            self.initial["attributes"] = services.planner_attributes(planner=latest)

    def video_sets(self) -> dict:
        """What the video sets are: the conditions and the videos' seconds
        (the build and its duration estimate both take these)."""
        data = self.cleaned_data
        return {
            "planners": list(data["planners"]),
            "algorithms": list(data["algorithms"]),
            "attributes": list(data["attributes"]),
            "sets_per_cell": data["sets_per_cell"],
            "seconds": data["seconds"],
            "before_seconds": data["before_seconds"],
        }


class SplitForm(forms.Form):
    """Two groups of evaluators by one demographic answer."""

    field = forms.ChoiceField(choices=[(name, name) for name in services.DEMOGRAPHICS])
    a = forms.MultipleChoiceField(choices=[], label="group A")
    b = forms.MultipleChoiceField(choices=[], label="group B")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        every = sorted(
            {
                (value, label)
                for choices in services.DEMOGRAPHICS.values()
                for value, label in choices.choices
            }
        )
        self.fields["a"].choices = every
        self.fields["b"].choices = every

    def clean(self):
        data = super().clean()
        field = data.get("field")
        if not field or "a" not in data or "b" not in data:
            return data
        allowed = set(services.DEMOGRAPHICS[field].values)
        for group in ("a", "b"):
            wrong = sorted(set(data[group]) - allowed)
            if wrong:
                self.add_error(
                    group,
                    f"{', '.join(wrong)} is not an answer to {field}; its answers "
                    f"are {', '.join(sorted(allowed))}",
                )
        if "a" not in data or "b" not in data:  # a group had a wrong answer
            return data
        both = sorted(set(data["a"]) & set(data["b"]))
        if both:
            raise forms.ValidationError(
                f"{', '.join(both)} is in both groups; a split needs two groups "
                "with no answer in common"
            )
        return data


class AboutYouForm(forms.Form):
    """The paper's four questions, each with "prefer not to say"."""

    gender = forms.ChoiceField(
        choices=Respondent.Gender.choices, widget=forms.RadioSelect, label="Gender"
    )
    age_band = forms.ChoiceField(
        choices=Respondent.AgeBand.choices, widget=forms.RadioSelect, label="Age"
    )
    education = forms.ChoiceField(
        choices=Respondent.Education.choices,
        widget=forms.RadioSelect,
        label="Highest education",
    )
    ai_experience = forms.ChoiceField(
        choices=Respondent.AIExperience.choices,
        widget=forms.RadioSelect,
        label="Experience with AI",
    )


# --- evaluation runs ------------------------------------------------------


PRESETS = ("cpu-demo", "paper")


def _optional_choice(label: str, **choices: str) -> forms.ChoiceField:
    """A choice a post may leave out: blank stands for the first choice, the
    one preselected."""
    return forms.ChoiceField(
        choices=list(choices.items()),
        initial=next(iter(choices)),
        required=False,
        label=label,
    )


class EvaluateForm(forms.Form):
    algorithms = forms.MultipleChoiceField(
        choices=[(a, a) for a in ALGORITHM_NAMES],
        initial=list(ALGORITHM_NAMES),
        widget=forms.CheckboxSelectMultiple,
    )
    preset = forms.ChoiceField(choices=[(p, p) for p in PRESETS], initial="cpu-demo")
    planner = forms.ChoiceField(
        choices=[
            ("fast", "fast: 32 plans, 3 DPM-Solver steps, 4 actions a plan"),
            (
                "idm",
                "fast, actions by inverse dynamics from the 4 best plans, "
                "guidance 1 (the README's measured runs)",
            ),
            (
                "physics",
                "as above, each plan first tried 32 steps in the simulator "
                "(beyond the paper: the planner uses the true physics)",
            ),
            ("paper", "paper: 256 plans, 10 DDIM steps, a plan every step"),
        ],
        # The best setting measured (README, "Measured runs").
        initial="idm",
        required=False,  # blank: fast
        label="Planner",
    )
    diffuser = forms.ChoiceField(
        choices=[
            ("", "the preset's (cpu-demo: 3,000 steps, noise prediction)"),
            ("long", "12,000 steps, v-prediction (cpu-demo; the README's runs)"),
        ],
        initial="long",  # the best measured: the README's runs
        required=False,
        label="AlignDiff training",
    )
    budget = _optional_choice(
        "Baseline training",
        steps="their presets' steps (minutes)",
        equal="as long as AlignDiff trains (the fair comparison)",
    )
    model = forms.ModelChoiceField(
        queryset=ModelArtifact.objects.none(),
        required=False,
        empty_label="new model from synthetic labels",
        label="Attribute model",
    )
    labels = forms.IntegerField(
        min_value=100, max_value=100_000, initial=3200, label="Synthetic labels"
    )
    models_from = forms.ModelChoiceField(
        queryset=Job.objects.none(),
        required=False,
        empty_label="train new ones",
        label="Trained models",
    )
    seeds = forms.IntegerField(
        min_value=1, max_value=10, initial=3, label="Evaluation seeds"
    )
    seed_set = _optional_choice(
        "Seed set",
        reporting="reporting (100 and up: for the figures you report)",
        tuning="tuning (0 and up: for choosing settings)",
    )
    final = forms.BooleanField(
        required=False,
        label="Final run (trained models evaluated again on reporting seeds)",
    )
    trials = forms.IntegerField(
        min_value=4, max_value=1000, initial=32, label="Trials per seed"
    )

    def __init__(self, *args, study, user, **kwargs):
        super().__init__(*args, **kwargs)
        self.study = study
        self.fields["model"].queryset = selectors.model_artifacts_usable_by(
            user=user
        ).filter(kind=ModelArtifact.Kind.ASM, env=study.env)
        # Another run's trained models, evaluated again (other planner, more
        # seeds or trials): the study's finished runs.
        self.fields["models_from"].queryset = study.jobs.filter(
            kind=Job.Kind.EVALUATE, status=Job.Status.DONE
        ).order_by("-created_at")
        self.fields["models_from"].label_from_instance = lambda job: (
            f"from run #{job.pk}"
        )

    def clean(self):
        data = super().clean()
        if data.get("diffuser") and data.get("preset") != "cpu-demo":
            self.add_error(
                "diffuser",
                "the 12,000-step v-prediction training is the cpu-demo preset's; "
                f"the {data.get('preset')} preset trains with its own settings",
            )
        source = data.get("models_from")
        if source is not None and not self.errors:
            model = data.get("model")
            try:
                services.evaluation.models_source(
                    study=self.study,
                    job_id=source.pk,
                    model=model.pk if model else None,
                    spec=self.spec(),
                    final=bool(data.get("final")),
                )
            except services.ServiceError as error:
                self.add_error("models_from", str(error))
        return data

    def spec(self) -> dict:
        from learning.evaluation.seeds import evaluation_seeds
        from learning.planning.planner import planner_preset  # torch: only when used

        data = self.cleaned_data
        return {
            "algorithms": list(data["algorithms"]),
            "preset": data["preset"],
            "planner": planner_preset(data["planner"] or "fast").to_dict(),
            "labels": data["labels"],
            "seeds": evaluation_seeds(
                data["seeds"], data.get("seed_set") or "reporting"
            ),
            "n_trials": data["trials"],
            "budget": data.get("budget") or "steps",  # blank: the first choice
            **copy.deepcopy(
                services.evaluation.DIFFUSER_CHOICES[data.get("diffuser") or ""]
            ),
        }
