from django.contrib import admin
from django.contrib.auth import views as auth_views
from django.urls import include, path, re_path
from django_ratelimit.decorators import ratelimit

from annotation import views
from annotation.views.common import login_rate

# Password guessing: failed or not, login attempts are counted per client.
_limit_logins = ratelimit(
    group="login", key="ip", rate=login_rate, method="POST", block=True
)
_login = _limit_logins(
    auth_views.LoginView.as_view(template_name="registration/login.html")
)
# The Django admin's own login form shares the count (its URLs read the
# site's ``login`` attribute).
admin.site.login = _limit_logins(admin.site.login)

urlpatterns = [
    path("healthz", views.healthz, name="healthz"),
    path("accounts/login/", _login, name="login"),
    path("accounts/logout/", auth_views.LogoutView.as_view(), name="logout"),
    path("django-admin/", admin.site.urls),
    re_path(r"^media/(?P<path>.+)$", views.media, name="media"),
    path("", include("annotation.urls")),
]
